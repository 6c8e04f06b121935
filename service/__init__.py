"""demcal service: FastAPI front, SQLite store, job queue, Python client and command line."""

__version__ = "0.2.0"

"""demcal service: FastAPI front, SQLite store, job queue, Python client and command line."""

__version__ = "0.1.0"

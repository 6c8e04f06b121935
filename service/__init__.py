"""demcal service: FastAPI front, SQLite store, job queue, Python client and command line."""

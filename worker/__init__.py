"""demcal worker: processes that claim simulation jobs from the SQLite queue and run them."""

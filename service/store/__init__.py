"""The store: the SQLite database (``db``), its tables (``models``), the job queue (``queue``),
the built-in rows (``seed``) and the job and worker states (``states``, pure Python)."""

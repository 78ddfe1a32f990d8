"""The worker: claims queued fits from the database and runs them."""

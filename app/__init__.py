"""The rlqr service's API (`app.api`, `app.main`) and the pieces it shares with the worker: the
service layer (`app.services`), the queue, the models, the database and the settings."""

"""The operations the API and the worker share, on datasets, fits, batches and evaluations.

A service function takes a session and the tenant it acts for, reads or writes the models
(through `app.fit_queue` for every change of a fit's state) and returns models or plain values; it
knows nothing of HTTP. What it refuses it raises as a `ServiceError`, which the API answers as
a problem naming the field (app/api/problems.py)."""

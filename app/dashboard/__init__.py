"""The dashboard: sign in with a key (kept in an HttpOnly cookie as a session token, never in a
URL); pages of fits, datasets and batches with paging, sorting and filters; a batch's comparison
of its fits; a fit's spec, timings, plots and controller, followed live, cancelled or deleted.

Server-rendered (Jinja2, templates/) with one small script and one style sheet served from
static/ (the Content-Security-Policy allows nothing else: no inline script or style). Pages
need a signed-in session (signed out, they send the browser to `/`); their images and the event
stream answer 401 instead. Every POST carries the page's CSRF token. Its routers leave it out of
the OpenAPI document (`include_in_schema=False`): it is no part of the API.

Its handlers are written as the API's (app/api/deps.py): `async def`, their database work one
call to the thread pool through the `Visitor` dependency: `visitor.run(work)` or, for a page,
`visitor.page(view)`, which run `work(session, tenant)` with a new session for the tenant of the
session cookie (`caller.run`: of the bearer key), and `visitor.sign_in`, `visitor.sign_out`.
Every form of a signed-in tenant goes through `form_action` (visitor.py; a refused one takes a
second call, its page read anew after the rollback). The one difference is where a page is
rendered: where the API's bodies are serialised on the event loop, a page that shows rows is
rendered inside its view, in the thread pool, because its templates read the rows the view
loaded, and a row loads what it has not read yet through its session, open only there (the
event loop is then spared the rendering too).

The modules: sign_in, assets, fits, datasets and batches (the routes, by page area); visitor
(the browser's session and how its work runs; `form_action`); pages (rendering, refusals,
redirects, cookies, the pager); queries (what the pages read beside the API's listings);
formatting (the templates' filters)."""

from app.dashboard import assets, batches, datasets, fits, sign_in

# The page areas, each with its `router`, in the order app/main.py includes them.
AREAS = (sign_in, assets, fits, datasets, batches)

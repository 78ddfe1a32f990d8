"""The dashboard's forms carry a CSRF token; a POST without the page's token is refused."""


def test_dashboard_forms_refuse_cross_site_requests(client, alice):
    key = alice["Authorization"].removeprefix("Bearer ")
    forged = client.post("/login", data={"key": key})  # no page was loaded: no token
    assert forged.status_code == 403 and forged.json()["errors"][0]["field"] == "csrf"
    page = client.get("/")
    csrf = page.cookies["rlqr_csrf"]
    assert f'value="{csrf}"' in page.text
    assert client.post("/login", data={"key": key, "csrf": "guessed"}).status_code == 403
    signed_in = client.post("/login", data={"key": key, "csrf": csrf}, follow_redirects=False)
    assert signed_in.status_code == 303 and "rlqr_session" in signed_in.cookies
    assert client.post("/logout", data={}, follow_redirects=False).status_code == 403
    assert "Sign out" in client.get("/").text  # the forged sign-out changed nothing
    assert client.post("/logout", data={"csrf": csrf}, follow_redirects=False).status_code == 303
    assert 'id="login"' in client.get("/").text

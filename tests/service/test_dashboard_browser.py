"""The dashboard in headless Chromium (Debian's chromium and chromium-driver, driven by
selenium) against the running service: sign in, the fits page, a fit's page, a batch's
comparison, a running fit followed live and cancelled. Screenshots of each page are saved in
the test's temporary directory (`service.screenshot_path`'s)."""

import shutil
import time

import pytest
from selenium import webdriver
from selenium.common.exceptions import WebDriverException
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from tests.service.processes import long_robust_fit

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver"
)
DARE = {"layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}


@pytest.fixture
def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # The flags this machine kind needs: no sandbox as root, and no calls out of a closed network.
    flags = "--headless --no-sandbox --disable-gpu --disable-dev-shm-usage --disable-background-networking"
    flags += " --disable-component-update --disable-sync --no-first-run --window-size=1400,1000"
    for flag in flags.split():
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    driver.implicitly_wait(5)
    yield driver
    driver.quit()


def wait_until(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if value := condition():
                return value
        except WebDriverException:  # an element of the page before a reload
            pass
        time.sleep(0.2)
    pytest.fail(f"waited {timeout} s for {what}")


def screenshot(browser, service, name: str) -> None:
    """The whole page (the window stretched to its height) as NAME.png beside the test's files."""
    height = browser.execute_script("return document.documentElement.scrollHeight")
    browser.set_window_size(1400, min(max(height + 150, 600), 6000))  # + the window frame
    browser.save_screenshot(str(service.screenshot_path.with_name(f"{name}.png")))
    browser.set_window_size(1400, 1000)


def loaded(browser, element) -> bool:
    return browser.execute_script("return arguments[0].complete && arguments[0].naturalWidth > 0", element)


def sign_in(browser, service) -> None:
    browser.get(str(service.base_url) + "/")
    browser.find_element(By.ID, "key").send_keys(service.headers["Authorization"].removeprefix("Bearer "))
    browser.find_element(By.CSS_SELECTOR, "#login button").click()
    browser.find_element(By.ID, "fits")


def test_sign_in_see_fits_open_one_and_compare_a_batch(service, browser, expert_payload):
    dataset = service.post("/v1/datasets", json=expert_payload | {"name": "expert demos"}).json()["id"]
    fit = service.post(
        "/v1/fits", json=DARE | {"dataset_id": dataset, "name": "dare, 5 steps", "tags": ["demo"]}
    )
    fit = fit.json()
    batch = service.post(
        "/v1/batches",
        json={
            "name": "lr sweep",
            "spec": DARE | {"dataset_id": dataset},
            "sweep": {"optimizer": [{"lr": 0.01}, {"lr": 0.05}]},
        },
    )
    assert batch.status_code == 202, batch.text
    batch = batch.json()
    wait_until(
        lambda: (
            service.get(f"/v1/batches/{batch['id']}").json()["counts"]["succeeded"] == 2
            and service.get(f"/v1/fits/{fit['id']}").json()["state"] == "succeeded"
        ),
        120,
        "the fits",
    )
    base = str(service.base_url)
    key = service.headers["Authorization"].removeprefix("Bearer ")

    browser.get(base + "/")
    browser.find_element(By.ID, "key").send_keys("not a key")
    browser.find_element(By.CSS_SELECTOR, "#login button").click()
    assert "not valid" in browser.find_element(By.ID, "error").text
    browser.find_element(By.ID, "key").send_keys(key)
    browser.find_element(By.CSS_SELECTOR, "#login button").click()
    table = browser.find_element(By.ID, "fits")
    assert "dare, 5 steps" in table.text and "succeeded" in table.text and "expert demos" in table.text
    assert len(table.find_elements(By.CSS_SELECTOR, "tbody tr")) == 3
    assert key not in browser.current_url
    cookies = {cookie["name"]: cookie for cookie in browser.get_cookies()}
    assert set(cookies) == {"rlqr_session", "rlqr_csrf"}
    assert all(c["httpOnly"] and c["sameSite"] == "Strict" and c["value"] != key for c in cookies.values())
    # A menu applies at once (the script submits its form): only the batch's fits.
    browser.find_element(By.CSS_SELECTOR, f"select[name=batch_id] option[value='{batch['id']}']").click()
    WebDriverWait(browser, 10).until(lambda b: "batch_id=" in b.current_url)
    assert len(browser.find_elements(By.CSS_SELECTOR, "#fits tbody tr")) == 2
    screenshot(browser, service, "fits")
    browser.find_element(By.LINK_TEXT, "clear").click()

    browser.find_element(By.LINK_TEXT, "dare, 5 steps").click()
    assert browser.find_element(By.ID, "state").text == "succeeded"
    assert len(browser.find_elements(By.CSS_SELECTOR, "#gain td")) == 2  # K is 1 x 2
    assert len(browser.find_elements(By.CSS_SELECTOR, "#expert-gain td")) == 2
    assert "relative error" in browser.find_element(By.ID, "gain-error").text.lower()
    # Every candidate gain on the evaluation set (a header, four candidates and the expert), the
    # recommended one marked.
    assert len(browser.find_elements(By.CSS_SELECTOR, "#candidates tr")) == 6
    assert "behaviour cloning" in browser.find_element(By.ID, "candidates").text
    assert "recommended" in browser.find_element(By.ID, "recommended").text
    assert "optimizer.lr" in browser.find_element(By.ID, "spec").text
    for plot in ("plot", "plot-model_errors", "plot-response", "plot-poles"):
        image = browser.find_element(By.ID, plot)
        WebDriverWait(browser, 20).until(lambda b, image=image: loaded(b, image), plot)
    screenshot(browser, service, "fit")
    browser.find_element(By.ID, "dataset-link").click()
    assert "expert demos" in browser.find_element(By.TAG_NAME, "h1").text
    screenshot(browser, service, "dataset")

    browser.find_element(By.LINK_TEXT, "Batches").click()
    browser.find_element(By.LINK_TEXT, "lr sweep").click()
    comparison = browser.find_element(By.ID, "comparison")
    assert "optimizer.lr" in comparison.text
    rows = comparison.find_elements(By.CSS_SELECTOR, "#comparison > tbody > tr")
    assert len(rows) == 2 and sorted(r.find_elements(By.CSS_SELECTOR, "td.swept")[0].text for r in rows) == [
        "0.01",
        "0.05",
    ]
    assert len(comparison.find_elements(By.CSS_SELECTOR, "#comparison > tbody > tr.best")) == 1
    image = browser.find_element(By.ID, "batch-plot")
    WebDriverWait(browser, 20).until(lambda b: loaded(b, image))
    screenshot(browser, service, "batch")
    browser.find_element(By.LINK_TEXT, "Datasets").click()
    assert "expert demos" in browser.find_element(By.ID, "datasets").text
    screenshot(browser, service, "datasets")

    browser.find_element(By.CSS_SELECTOR, "header form button").click()
    assert browser.find_elements(By.ID, "login")


def test_a_running_fit_advances_live_and_is_cancelled_from_its_page(service, browser, expert_payload):
    fit_id = long_robust_fit(service, service.headers, expert_payload, iterations=2000)
    sign_in(browser, service)
    browser.get(f"{service.base_url}/fits/{fit_id}")
    browser.execute_script("window.notReloaded = true")  # gone if the page reloads
    state = browser.find_element(By.ID, "state")

    def iteration() -> int:
        return int(browser.find_element(By.ID, "iteration").text)

    wait_until(lambda: state.text == "running" and iteration() > 0, 90, "the fit to run")
    first, plot_source = iteration(), browser.find_element(By.ID, "plot").get_attribute("src")
    wait_until(lambda: iteration() > first, 30, "progress")
    wait_until(
        lambda: browser.find_element(By.ID, "plot").get_attribute("src") != plot_source, 30, "a new plot"
    )
    assert "?t=" in browser.find_element(By.ID, "plot").get_attribute("src")
    assert browser.execute_script("return window.notReloaded") is True  # live, without a reload
    progress = browser.find_element(By.ID, "progress")
    assert int(progress.get_attribute("value")) >= first and progress.get_attribute("max") == "2000"
    screenshot(browser, service, "running")

    browser.find_element(By.ID, "cancel").click()  # a form POST, then the page again
    wait_until(lambda: browser.find_element(By.ID, "state").text == "cancelled", 60, "the cancel")
    assert service.get(f"/v1/fits/{fit_id}").json()["state"] == "cancelled"
    assert not browser.find_elements(By.ID, "cancel")
    assert browser.find_elements(By.ID, "partial")  # its last parameters, kept as a partial controller
    screenshot(browser, service, "cancelled")

    browser.find_element(By.ID, "delete").click()
    browser.switch_to.alert.accept()  # the script asks first
    WebDriverWait(browser, 10).until(lambda b: b.current_url.rstrip("/") == str(service.base_url))
    assert service.get(f"/v1/fits/{fit_id}").status_code == 404

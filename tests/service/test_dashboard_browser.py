"""The dashboard in headless Chromium (Debian's chromium and chromium-driver, driven by
selenium) against the running service."""

import shutil
import time

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver"
)


@pytest.fixture
def browser():
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # The flags this machine kind needs: no sandbox as root, and no calls out of a closed network.
    flags = "--headless --no-sandbox --disable-gpu --disable-dev-shm-usage --disable-background-networking"
    for flag in (flags + " --disable-component-update --disable-sync --no-first-run").split():
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    driver.implicitly_wait(5)
    yield driver
    driver.quit()


def test_sign_in_see_fits_and_open_one(service, browser, expert_payload):
    dataset = service.post("/v1/datasets", json=expert_payload).json()["id"]
    fit = service.post(
        "/v1/fits",
        json={"dataset_id": dataset, "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5},
    ).json()
    deadline = time.monotonic() + 90
    while service.get(f"/v1/fits/{fit['id']}").json()["state"] != "succeeded":
        assert time.monotonic() < deadline
        time.sleep(0.3)
    base = str(service.base_url)
    key = service.headers["Authorization"].removeprefix("Bearer ")

    browser.get(base + "/")
    browser.find_element(By.ID, "key").send_keys("not a key")
    browser.find_element(By.CSS_SELECTOR, "#login button").click()
    assert "not valid" in browser.find_element(By.ID, "error").text

    browser.find_element(By.ID, "key").send_keys(key)
    browser.find_element(By.CSS_SELECTOR, "#login button").click()
    table = browser.find_element(By.ID, "fits")
    assert fit["id"] in table.text and "succeeded" in table.text
    assert key not in browser.current_url
    cookies = {cookie["name"]: cookie for cookie in browser.get_cookies()}
    assert set(cookies) == {"rlqr_session", "rlqr_csrf"}
    assert all(c["httpOnly"] and c["sameSite"] == "Strict" and c["value"] != key for c in cookies.values())

    browser.find_element(By.LINK_TEXT, fit["id"]).click()
    assert browser.find_element(By.ID, "state").text == "succeeded"
    assert len(browser.find_elements(By.CSS_SELECTOR, "#gain td")) == 2  # K is 1 x 2
    # The learned gain beside the two baselines, and the identified model.
    assert len(browser.find_elements(By.CSS_SELECTOR, "#baselines tr")) == 4
    assert "behaviour cloning" in browser.find_element(By.ID, "baselines").text
    plot = browser.find_element(By.ID, "plot")
    assert browser.execute_script("return arguments[0].complete && arguments[0].naturalWidth", plot) > 0
    browser.save_screenshot(str(service.screenshot_path))

    browser.find_element(By.CSS_SELECTOR, "header form button").click()
    assert browser.find_elements(By.ID, "login")

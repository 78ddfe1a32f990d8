"""Property-based tests of every listing parameter and label (hypothesis, in process, on both
databases): whatever a caller sends answers 200 or a 422 naming the parameter (never a 500),
and what is stored is what was sent."""

import string
from datetime import UTC, datetime, timedelta, timezone

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from app.metrics import FILTERABLE
from app.schemas import UNSAFE_WHY
from app.services.queries import COLUMNS, MOST_FILTERS
from tests.service.conftest import BOTH_DATABASES

pytestmark = BOTH_DATABASES
EXAMPLES = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
OPERATORS = ("=", "!=", "<", "<=", ">", ">=")
FIELDS = (
    *FILTERABLE,
    *COLUMNS,
    "spec.seed",
    "spec.iterations",
    "spec.optimizer.lr",
    "spec.loss",
    "spec.layer",
)

times = st.builds(
    lambda moment, offset: moment.replace(tzinfo=timezone(offset)),
    st.datetimes(min_value=datetime(1, 1, 1), max_value=datetime(9999, 12, 31, 23, 59, 59)),
    st.timedeltas(min_value=-timedelta(hours=23, minutes=59), max_value=timedelta(hours=23, minutes=59)),
)
values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**80), max_value=2**80).map(str),
    times.map(datetime.isoformat),
    st.datetimes().map(datetime.isoformat),  # no zone: UTC
    st.sampled_from(["queued", "dare", "robust", "action", "", "1e400", "-0", "0x10", "2026-13-45", "NaN"]),
    st.text(max_size=30),
)
fields = st.one_of(
    st.sampled_from(FIELDS), st.text(alphabet=string.ascii_letters + "._", min_size=1, max_size=20)
)
filters = st.builds(lambda f, op, v: f"{f}{op}{v}", fields, st.sampled_from(OPERATORS), values)


@pytest.fixture
def settings(settings):
    """The tenant's rate lifted: the examples come faster than 100 requests a second."""
    return settings.model_copy(update={"rate_limit": "1000000/second"})


@pytest.fixture
def fits(client, alice, expert_payload) -> list[str]:
    """Three queued fits of alice's, of different seeds, learning rates and layers."""
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
    made = []
    for seed, lr, layer in ((0, 0.01, "dare"), (2**63 - 1, 5e-324, "robust"), (7, 10.0, "lmi")):
        spec = {"dataset_id": dataset, "layer": layer, "iterations": 2, "seed": seed, "optimizer": {"lr": lr}}
        answer = client.post("/v1/fits", json=spec | {"tags": ["t"]}, headers=alice)
        assert answer.status_code == 202, answer.text
        made.append(answer.json()["id"])
    return made


def refused_naming(answer, field: str) -> bool:
    return answer.status_code == 422 and answer.json()["errors"][0]["field"] == field


@EXAMPLES
@given(asked=st.lists(filters, min_size=1, max_size=MOST_FILTERS + 3))
def test_any_filters_answer_a_page_or_a_422_on_filter(client, alice, fits, asked):
    answer = client.get("/v1/fits", params={"filter": asked}, headers=alice)
    assert answer.status_code == 200 or refused_naming(answer, "filter"), (asked, answer.text)
    if len(asked) > MOST_FILTERS:
        assert answer.status_code == 422
    if answer.status_code == 200:
        assert {f["id"] for f in answer.json()["items"]} <= set(fits)


@EXAMPLES
@given(moment=times, op=st.sampled_from(OPERATORS))
@example(moment=datetime(9999, 12, 31, 23, 59, 59, tzinfo=timezone(-timedelta(hours=5))), op=">")  # was a 500
@example(moment=datetime(1, 1, 1, tzinfo=timezone(timedelta(hours=5))), op="<=")  # before year 1 in UTC
def test_a_time_filter_holds_for_exactly_the_fits_it_says(client, alice, fits, moment, op):
    answer = client.get("/v1/fits", params={"filter": f"created_at{op}{moment.isoformat()}"}, headers=alice)
    try:
        bound = moment.astimezone(UTC)
    except OverflowError:  # past year 9999 or before year 1 in UTC
        assert refused_naming(answer, "filter"), answer.text
        return
    assert answer.status_code == 200, answer.text
    compare = {"=": bound.__eq__, "!=": bound.__ne__, "<": bound.__gt__, "<=": bound.__ge__}
    compare |= {">": bound.__lt__, ">=": bound.__le__}
    listed = {f["id"] for f in answer.json()["items"]}
    every = client.get("/v1/fits", headers=alice).json()["items"]
    assert listed == {f["id"] for f in every if compare[op](datetime.fromisoformat(f["created_at"]))}


@EXAMPLES
@given(sort=st.one_of(st.sampled_from(FIELDS).map(lambda f: f"-{f}"), fields, st.text(max_size=30)))
def test_any_sort_answers_a_page_or_a_422_on_sort(client, alice, fits, sort):
    answer = client.get("/v1/fits", params={"sort": sort}, headers=alice)
    assert answer.status_code == 200 or refused_naming(answer, "sort"), (sort, answer.text)
    if answer.status_code == 200:
        assert sorted(f["id"] for f in answer.json()["items"]) == sorted(fits)


@EXAMPLES
@given(page_size=st.integers(min_value=-(2**70), max_value=2**70))
def test_any_page_size_answers_a_page_or_a_422_on_page_size(client, alice, fits, page_size):
    answer = client.get("/v1/fits", params={"page_size": page_size}, headers=alice)
    if page_size < 1:
        assert refused_naming(answer, "page_size"), answer.text
    else:
        assert answer.status_code == 200 and len(answer.json()["items"]) == min(page_size, 3)


labels = st.text(max_size=70)


@EXAMPLES
@given(
    name=st.one_of(st.none(), labels),
    tags=st.one_of(st.none(), st.lists(labels, max_size=22)),
    notes=st.one_of(st.none(), labels),
)
def test_any_labels_are_stored_as_sent_or_refused_naming_the_field(client, alice, fits, name, tags, notes):
    fit = fits[0]
    before = client.get(f"/v1/fits/{fit}", headers=alice).json()
    body = {"name": name, "tags": tags, "notes": notes}
    answer = client.patch(f"/v1/fits/{fit}", json=body, headers=alice)
    after = client.get(f"/v1/fits/{fit}", headers=alice).json()
    if answer.status_code != 200:
        assert answer.status_code == 422, answer.text
        assert answer.json()["errors"][0]["field"].split("[")[0] in ("name", "tags", "notes"), answer.text
        assert {k: after[k] for k in ("name", "tags", "notes")} == {
            k: before[k] for k in ("name", "tags", "notes")
        }
        return
    assert after["name"] == name  # null clears it
    assert after["tags"] == (before["tags"] if tags is None else sorted(set(tags)))
    assert after["notes"] == (before["notes"] if notes is None else notes)
    for tag in after["tags"]:  # each stored tag finds the fit
        found = client.get("/v1/fits", params={"tag": tag}, headers=alice).json()["items"]
        assert fit in [f["id"] for f in found]


@pytest.mark.parametrize(
    ("field", "text"),
    [
        ("name", "\x1b[31mred"),
        ("name", "a\u202eb"),
        ("name", "two\nlines"),
        ("tags", "a\u200b"),
        ("tags", "\ufeffbom"),
        ("notes", "bell\x07"),
    ],
)
def test_control_and_invisible_characters_are_refused_in_labels(client, alice, fits, field, text):
    answer = client.patch(
        f"/v1/fits/{fits[0]}", json={field: [text] if field == "tags" else text}, headers=alice
    )
    assert answer.status_code == 422 and UNSAFE_WHY in answer.json()["detail"], answer.text


def test_what_scripts_and_text_need_is_kept_in_labels(client, alice, fits):
    kept = {
        "name": "رسم\u200cالخط 👨\u200d👩\u200d👧 café",
        "tags": ["Ω", "a b"],
        "notes": "line 1\nline 2\tand a tab",
    }
    answer = client.patch(f"/v1/fits/{fits[0]}", json=kept, headers=alice)
    assert answer.status_code == 200, answer.text
    assert {k: answer.json()[k] for k in kept} == kept | {"tags": sorted(kept["tags"])}

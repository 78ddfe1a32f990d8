"""The upload formats against files no schema describes: compressed bombs, lying headers,
truncated and corrupted archives, non-real dtypes, out-of-order CSV steps. The parser either
returns trajectories that are the file's numbers or refuses with an error naming `file`;
nothing else (no other exception, no silent change of the numbers)."""

import csv
import io
import struct
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given
from hypothesis import settings as hypothesis_settings
from hypothesis import strategies as st

from app.core.config import Settings
from app.services.errors import InvalidError
from app.services.uploads import parse

LIMITS = Settings()
FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def datasets(draw: st.DrawFn) -> list[tuple[np.ndarray, np.ndarray]]:
    n, m = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    lengths = draw(st.lists(st.integers(1, 5), min_size=1, max_size=4))
    return [
        (
            np.array(
                draw(st.lists(st.lists(FINITE, min_size=n, max_size=n), min_size=t + 1, max_size=t + 1))
            ),
            np.array(draw(st.lists(st.lists(FINITE, min_size=m, max_size=m), min_size=t, max_size=t))),
        )
        for t in lengths
    ]


def npz(arrays: dict[str, np.ndarray], compressed: bool = True) -> bytes:
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return buffer.getvalue()


def npz_of(dataset: list[tuple[np.ndarray, np.ndarray]], compressed: bool) -> bytes:
    if len({len(a) for _, a in dataset}) == 1:
        return npz(
            {"states": np.stack([s for s, _ in dataset]), "actions": np.stack([a for _, a in dataset])},
            compressed,
        )
    arrays = {f"states_{i}": s for i, (s, _) in enumerate(dataset)}
    return npz(arrays | {f"actions_{i}": a for i, (_, a) in enumerate(dataset)}, compressed)


def csv_of(dataset: list[tuple[np.ndarray, np.ndarray]]) -> bytes:
    n, m = dataset[0][0].shape[1], dataset[0][1].shape[1]
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(
        ["trajectory", "step", *(f"x{i + 1}" for i in range(n)), *(f"u{i + 1}" for i in range(m))]
    )
    for name, (states, actions) in enumerate(dataset):
        for step, x in enumerate(states):
            u = [repr(float(v)) for v in actions[step]] if step < len(actions) else [""] * m
            writer.writerow([f"run {name}", step, *(repr(float(v)) for v in x), *u])
    return text.getvalue().encode()


def refusal(filename: str, content: bytes, limits: Settings = LIMITS) -> str:
    with pytest.raises(InvalidError) as raised:
        parse(filename, content, limits)
    assert raised.value.field == "file"
    return str(raised.value)


@hypothesis_settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dataset=datasets(), compressed=st.booleans())
def test_every_valid_file_reads_back_as_its_numbers(dataset, compressed):
    for filename, content in (("d.npz", npz_of(dataset, compressed)), ("d.csv", csv_of(dataset))):
        trajectories = parse(filename, content, LIMITS)
        assert [(t.states, t.actions) for t in trajectories] == [(s.tolist(), a.tolist()) for s, a in dataset]


@hypothesis_settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dataset=datasets(), data=st.data())
def test_truncated_or_corrupted_files_are_refused_or_read_as_they_are(dataset, data):
    """Truncated anywhere, or with bytes overwritten anywhere: an `file` refusal, or (where the
    damage left a well-formed file, as a CSV cut at a line's end) numbers that are in the file."""
    for filename, content in (
        ("d.npz", npz_of(dataset, data.draw(st.booleans()))),
        ("d.csv", csv_of(dataset)),
    ):
        cut = data.draw(st.integers(0, len(content) - 1))
        where = data.draw(st.integers(0, len(content) - 1))
        noise = data.draw(st.binary(min_size=1, max_size=8))
        for damaged in (content[:cut], content[:where] + noise + content[where + len(noise) :]):
            try:
                trajectories = parse(filename, damaged, LIMITS)
            except InvalidError as error:
                assert error.field == "file"
                continue
            for t in trajectories:
                assert np.isfinite(t.states).all() and np.isfinite(t.actions).all()


def npy_member(header: dict, data: bytes = b"") -> bytes:
    """A .npy file with any header, true or not, and any data after it."""
    buffer = io.BytesIO()
    np.lib.format.write_array_header_1_0(buffer, header)
    return buffer.getvalue() + data


def archive(members: dict[str, bytes], method: int = zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=method) as zipped:
        for name, content in members.items():
            zipped.writestr(name, content)
    return buffer.getvalue()


def test_shapes_past_the_limits_are_refused_from_the_header_before_any_data():
    """A header declaring 16 GB of float64, with no data behind it: refused on the shape alone."""
    for shape, expected in (
        ((100, 10_001, 20), "may be at most"),
        ((1_000, 1_001, 20), "more than 2000000 numbers"),
        ((4, 3), "it must be (N, T+1, n)"),
    ):
        header = {"descr": "<f8", "fortran_order": False, "shape": shape}
        content = archive({"states.npy": npy_member(header), "actions.npy": npy_member(header)})
        assert expected in refusal("bomb.npz", content)


def test_a_small_archive_that_inflates_to_gigabytes_is_read_no_further_than_its_header_says():
    """Each member's deflate stream holds 512 MiB of zeros behind a header declaring a few
    numbers: the parser reads those and stops, and what it allocates stays small."""
    bomb = inflating_archive(
        {
            "states": npy_member({"descr": "<f8", "fortran_order": False, "shape": (2, 4, 2)}),
            "actions": npy_member({"descr": "<f8", "fortran_order": False, "shape": (2, 3, 1)}),
        },
        zeros_mib=512,
    )
    assert len(bomb) < 2 << 20  # 2 MiB inflating to 1 GiB
    tracemalloc.start()
    try:
        trajectories = parse("bomb.npz", bomb, LIMITS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert [(len(t.states), len(t.actions)) for t in trajectories] == [(4, 3), (4, 3)]
    assert peak < 20 << 20, f"{peak / 2**20:.0f} MiB allocated"


def inflating_archive(headers: dict[str, bytes], zeros_mib: int) -> bytes:
    """A zip whose members are deflate streams of a .npy header followed by `zeros_mib` MiB of
    zeros, with a directory that declares the sizes and CRCs honestly (written by hand:
    zipfile would need the gigabytes in memory)."""
    buffer = io.BytesIO()
    directory = []
    for name, header in headers.items():
        compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
        chunk = bytes(1 << 20)
        parts, crc = [compressor.compress(header)], zlib.crc32(header)
        for _ in range(zeros_mib):
            parts.append(compressor.compress(chunk))
            crc = zlib.crc32(chunk, crc)
        compressed = b"".join(parts) + compressor.flush()
        size = len(header) + (zeros_mib << 20)
        filename = f"{name}.npy".encode()
        directory.append((filename, crc, len(compressed), size, buffer.tell()))
        local = struct.pack(
            "<4s5H3I2H", b"PK\x03\x04", 20, 0, 8, 0, 0, crc, len(compressed), size, len(filename), 0
        )
        buffer.write(local + filename + compressed)
    start = buffer.tell()
    for filename, crc, compressed_size, size, offset in directory:
        central = struct.pack(
            "<4s6H3I5H2I",
            b"PK\x01\x02",
            20,
            20,
            0,
            8,
            0,
            0,
            crc,
            compressed_size,
            size,
            len(filename),
            0,
            0,
            0,
            0,
            0,
            offset,
        )
        buffer.write(central + filename)
    end = struct.pack(
        "<4s4H2IH", b"PK\x05\x06", 0, 0, len(directory), len(directory), buffer.tell() - start, start, 0
    )
    return buffer.getvalue() + end


GOOD_STATES, GOOD_ACTIONS = np.zeros((2, 4, 2)), np.ones((2, 3, 1))


@pytest.mark.parametrize(
    ("states", "expected"),
    [
        (GOOD_STATES.astype(complex) + 1j, "dtype complex128 is not real"),
        (GOOD_STATES.astype(bool), "dtype bool is not real"),
        (GOOD_STATES.astype(str), "is not real"),
        (GOOD_STATES.astype("datetime64[s]"), "is not real"),
        (np.where(np.arange(16).reshape(2, 4, 2) == 5, np.nan, 0.0), "trajectory 0: states[2, 1] is nan"),
        (np.full((2, 4, 2), np.inf), "trajectory 0: states[0, 0] is inf"),
        (np.full((2, 4, 2), 1e4000, dtype=np.longdouble), "is inf"),  # finite as float128, not as float64
    ],
)
def test_numbers_that_are_not_finite_reals_are_refused(states, expected):
    assert expected in refusal("bad.npz", npz({"states": states, "actions": GOOD_ACTIONS}))


def test_real_dtypes_of_any_width_order_and_layout_are_read_as_float64():
    states = np.arange(16).reshape(2, 4, 2)
    for variant in (
        states.astype(np.int8),
        states.astype(">f8"),
        states.astype(np.float16),
        np.asfortranarray(states),
    ):
        (first, second) = parse("ok.npz", npz({"states": variant, "actions": GOOD_ACTIONS}), LIMITS)
        assert first.states == states[0].tolist() and second.states == states[1].tolist()


def test_npy_format_2_and_every_zip_compression_method_python_reads_are_accepted():
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, GOOD_STATES, version=(2, 0))
    states_v2 = buffer.getvalue()
    actions = io.BytesIO()
    np.lib.format.write_array(actions, GOOD_ACTIONS)
    for method in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA):
        content = archive({"states.npy": states_v2, "actions.npy": actions.getvalue()}, method)
        assert len(parse("ok.npz", content, LIMITS)) == 2


@pytest.mark.parametrize(
    ("members", "expected"),
    [
        ({"states": GOOD_STATES, "actions": GOOD_ACTIONS, "notes": np.zeros(1)}, "unexpected: 'notes'"),
        ({"states": GOOD_STATES}, "expected arrays states and actions"),
        (
            {"states_0": GOOD_STATES[0], "actions_0": GOOD_ACTIONS[0], "states_2": GOOD_STATES[1]},
            "missing: actions_1",
        ),
        ({"states_0": GOOD_STATES, "actions_0": GOOD_ACTIONS}, "it must be (T+1, n)"),
        ({"states": GOOD_STATES, "actions": GOOD_ACTIONS[:1]}, "2 trajectories of states but 1 of actions"),
        ({"states": GOOD_STATES[..., None], "actions": GOOD_ACTIONS}, "it must be (N, T+1, n)"),
        ({"states": GOOD_STATES[:, :1], "actions": GOOD_ACTIONS[:, :0]}, "needs at least two steps"),
        ({"states": GOOD_STATES[:, :, :0], "actions": GOOD_ACTIONS}, "trajectory 0: "),
    ],
)
def test_archives_with_other_arrays_than_the_formats_are_refused(members, expected):
    assert expected in refusal("bad.npz", npz(members))


def test_archives_that_are_not_plain_npz_files_are_refused():
    good = {"states.npy": npy_bytes(GOOD_STATES), "actions.npy": npy_bytes(GOOD_ACTIONS)}
    with pytest.warns(UserWarning, match="Duplicate name"):
        twice = archive(good | {"x": b""}, zipfile.ZIP_STORED).replace(b"x", b"y")
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w") as zipped:
            for name, content in [*good.items(), ("states.npy", good["states.npy"])]:
                zipped.writestr(name, content)
    unknown_method = bytearray(archive(good, zipfile.ZIP_DEFLATED))
    for header in (b"PK\x03\x04", b"PK\x01\x02"):  # method 8 (deflate) -> 99, in both headers
        at = unknown_method.find(header)
        while at != -1:
            method_offset = at + (8 if header == b"PK\x03\x04" else 10)
            unknown_method[method_offset : method_offset + 2] = struct.pack("<H", 99)
            at = unknown_method.find(header, at + 4)
    pickled = io.BytesIO()
    np.save(pickled, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    header_lie = npy_member({"descr": "<f8", "fortran_order": False, "shape": (2, 4, 2)}, b"\0" * 8)
    for content, expected in (
        (buffer.getvalue(), "appears twice"),
        (archive(good | {"readme.txt": b"hi"}), "must be a .npy array"),
        (bytes(unknown_method), "not readable"),
        (archive({"states.npy": pickled.getvalue(), "actions.npy": good["actions.npy"]}), "dtype object"),
        (archive({"states.npy": header_lie, "actions.npy": good["actions.npy"]}), "not readable"),
        (
            archive({"states.npy": b"\x93NUMPY\x09\x00" + bytes(20), "actions.npy": good["actions.npy"]}),
            "version",
        ),
        (archive({"states.npy": b"not an array", "actions.npy": good["actions.npy"]}), "not readable"),
        (b"", "not readable"),
        (b"PK\x05\x06" + bytes(18), "expected arrays"),
    ):
        assert expected in refusal("bad.npz", content), expected
    del twice


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


CSV_HEADER = "trajectory,step,x1,x2,u1\n"


def test_csv_as_spreadsheets_write_it_is_read():
    rows = "a,0,1,0,-0.5\r\na,1,0.5,0,-0.2\r\nb,0,0,1,0.1\r\na,2,0.3,0,\r\nb,1,0,0.9,\r\n\r\n"
    for content in (
        (CSV_HEADER.replace("\n", "\r\n") + rows).encode("utf-8-sig"),  # Excel: BOM and CRLF
        (CSV_HEADER.replace(",", " , ") + rows.replace("\r\n", "\n")).encode(),  # spaces around names
    ):
        a, b = parse("d.csv", content, LIMITS)
        assert (a.states, a.actions) == ([[1, 0], [0.5, 0], [0.3, 0]], [[-0.5], [-0.2]])
        assert (b.states, b.actions) == ([[0, 1], [0, 0.9]], [[0.1]])


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (CSV_HEADER + "a,1,0,0,0\na,0,0,0,\n", "line 2: step '1', expected 0"),
        (CSV_HEADER + "a,0,0,0,0\na,2,0,0,\n", "line 3: step '2', expected 1"),
        (CSV_HEADER + "a,0,0,0,0\na,0,0,0,\n", "line 3: step '0', expected 1"),
        (CSV_HEADER + "a,0,0,0,\na,1,0,0,\n", "ended at line 2"),
        (CSV_HEADER + "a,0,0,0,0\na,1,0,0,0\n", "the last step's u cells must be empty"),
        (CSV_HEADER + "a,0,nan,0,0\na,1,0,0,\n", "line 2, x1: 'nan'; numbers must be finite"),
        (CSV_HEADER + "a,0,1e999,0,0\na,1,0,0,\n", "line 2, x1: '1e999'; numbers must be finite"),
        (CSV_HEADER + "a,0,0,,0\na,1,0,0,\n", "line 2, x2: '' is not a number"),
        (CSV_HEADER + "a,0,0,0x1,0\na,1,0,0,\n", "line 2, x2: '0x1' is not a number"),
        (CSV_HEADER + "a,0,0,0\n", "line 2: 4 cells, the header has 5"),
        (CSV_HEADER + "a,0,1,2,\n", "trajectory 'a': a trajectory needs at least two steps"),
        ("trajectory,step,x2,x1,u1\na,0,0,0,0\n", "the CSV header must be"),
        ("trajectory,step,x1,u1,x2\na,0,0,0,0\n", "the CSV header must be"),
        ("trajectory,step,x1,x2\na,0,0,0\n", "the CSV header must be"),
        ("trajectory;step;x1;u1\na;0;0;\n", "the CSV header must be"),
        (CSV_HEADER, "a header but no rows"),
        ("", "the CSV file is empty"),
        (CSV_HEADER + "a,0," + "9" * 200_000 + ",0,0\n", "not a readable CSV file"),
    ],
)
def test_csv_files_out_of_order_or_malformed_are_refused_at_their_line(content, expected):
    assert expected in refusal("bad.csv", content.encode())


def test_csv_that_is_not_utf8_is_refused():
    assert "not UTF-8" in refusal("bad.csv", (CSV_HEADER + "é,0,0,0,\n").encode("latin-1"))


def test_both_formats_stop_at_the_dataset_limits():
    small = Settings(max_dataset_values=20, max_trajectories=2, max_trajectory_length=3)
    rows = "".join(f"{i},0,0,0,0\n{i},1,0,0,\n" for i in range(3))
    assert "more than 2 trajectories" in refusal("big.csv", (CSV_HEADER + rows).encode(), small)
    steps = "".join(f"a,{t},0,0,0\n" for t in range(5))
    assert "more than 3 steps" in refusal("long.csv", (CSV_HEADER + steps).encode(), small)
    full = "".join(f"{i},{t},0,0,0\n" for i in range(2) for t in range(3)) + "0,3,0,0,\n1,3,0,0,\n"
    assert "more than 20 numbers" in refusal("big.csv", (CSV_HEADER + full).encode(), small)
    assert "more than 20 numbers" in refusal(
        "big.npz", npz({"states": GOOD_STATES, "actions": GOOD_ACTIONS}), small
    )
    narrow = Settings(max_state_dim=1)
    assert "2 states and 1 inputs; at most 1 and 20" in refusal(
        "wide.csv", (CSV_HEADER + "a,0,0,0,\n").encode(), narrow
    )

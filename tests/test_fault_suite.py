"""Every reader against generated malformed input (hypothesis): it returns a
valid result or raises a :class:`~bcvt_jax.BcvtError` with a one-line message,
never another exception, a traceback or a NaN.

Inputs per reader: ``EXAMPLES`` generated files, each a valid file of
``data/`` (or made here) with random damage: cells replaced by text, NaN,
infinities or huge numbers, rows dropped, repeated or swapped, the file cut
anywhere, bytes that are not UTF-8; and, for parameter files, random tables.
"""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bcvt_jax as bcvt
from bcvt_jax._sweep import read_designs

DATA = Path(__file__).parent.parent / "data"
EXAMPLES = 200
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

cells = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "1e15", "", "x", "0", "-1",
                     "1,2", "\t", "0x10", "1e-320", "+", "--5"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
)


@st.composite
def damaged(draw, lines: list[str], sep: str):
    """``lines`` (a header, then rows) with a few random faults."""
    out = list(lines)
    for _ in range(draw(st.integers(1, 4))):
        if not out:
            break
        kind = draw(st.sampled_from(["cell", "cell", "drop", "repeat", "swap", "cut", "bytes",
                                     "header"]))
        i = draw(st.integers(0, len(out) - 1))
        if kind == "cell":
            fields = out[i].split(sep)
            fields[draw(st.integers(0, len(fields) - 1))] = draw(cells)
            out[i] = sep.join(fields)
        elif kind == "drop":
            del out[i:i + draw(st.integers(1, 50))]
        elif kind == "repeat":
            out.insert(i, out[i])
        elif kind == "swap":
            j = draw(st.integers(0, len(out) - 1))
            out[i], out[j] = out[j], out[i]
        elif kind == "cut":
            out = out[:i] + [out[i][:draw(st.integers(0, len(out[i])))]]
        elif kind == "header":
            fields = out[0].split(sep)
            fields[draw(st.integers(0, len(fields) - 1))] = draw(st.text(max_size=8))
            out[0] = sep.join(fields)
    text = "\n".join(out).encode()
    if kind == "bytes" or draw(st.booleans()) and draw(st.booleans()):
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.binary(min_size=1, max_size=4)) + text[at:]
    return text


def _check(read, path: Path, data: bytes,
           allowed=(bcvt.RigLogWarning, bcvt.FitWarning, bcvt.CalibrationWarning)):
    """``read(path)`` returns something whose numbers are finite, or raises a
    BcvtError with a one-line message; any other exception or warning fails."""
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for w in allowed:
            warnings.simplefilter("ignore", w)
        try:
            got = read(path)
        except bcvt.BcvtError as e:
            assert str(e) and "\n" not in str(e), repr(str(e))
            return None
    return got


def _finite(*arrays):
    for a in arrays:
        assert np.all(np.isfinite(np.asarray(a, float)))


# --- parameter files -------------------------------------------------------------------

names = st.one_of(st.sampled_from(bcvt.PARAMETER_NAMES), st.text(min_size=1, max_size=10))
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20),
                   st.booleans(), st.text(max_size=5), st.lists(st.floats(), max_size=2))


@SETTINGS
@given(table=st.dictionaries(names, values, max_size=6),
       extra=st.dictionaries(st.sampled_from(["rig", "uncertainty", "fit", "other"]),
                             st.dictionaries(st.text(min_size=1, max_size=8), values,
                                             max_size=3), max_size=2),
       junk=st.binary(max_size=6))
def test_parameter_files(tmp_path_factory, table, extra, junk):
    path = tmp_path_factory.mktemp("params") / "p.toml"
    text = tomli_w.dumps({"params": table, **extra}).encode()
    for data in (text, text + junk):
        p = _check(bcvt.load_params, path, data)
        if p is not None:
            _finite(*[v for v in (getattr(p, n) for n in bcvt.PARAMETER_NAMES)
                      if v is not None])
            bcvt.validate(p)
        rig = _check(bcvt.load_rig, path, data)
        if rig is not None and rig[1] is not None:  # None: no [rig] table, the defaults
            assert all(math.isfinite(v) for v in vars(rig[1]).values())


# --- CSV tables: design targets and design grids ----------------------------------------

TARGET = ["rpm,brake_torque,speed_ratio", "200,2.5,0.05", "300,2.5,0.06", "400,5,0.05",
          "500,7,0.04"]
GRID = ["r2,k_spring", "0.03,24", "0.032,26", "0.034,30"]


@SETTINGS
@given(data=damaged(TARGET, ","))
def test_target_curves(tmp_path_factory, data):
    t = _check(bcvt.read_target, tmp_path_factory.mktemp("t") / "target.csv", data)
    if t is not None:
        _finite(t.rpm, t.brake_torque, t.speed_ratio)


@SETTINGS
@given(data=damaged(GRID, ","))
def test_design_grids(tmp_path_factory, data):
    g = _check(read_designs, tmp_path_factory.mktemp("g") / "grid.csv", data)
    if g is not None:
        _finite(g.values)


# --- rig logs --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def processed_lines():
    lines = (DATA / "logs" / "processed" / "cycles_300rpm_2.5Nm.csv").read_text().splitlines()
    return lines[:1 + 2 * 500:4] + lines[1 + 2 * 500:1 + 3 * 500:4]  # 3 cycles, every 4th row


@pytest.fixture(scope="module")
def raw_lines():
    lines = (DATA / "logs" / "raw" / "raw_400rpm_0Nm.txt").read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln[:1].isdigit())
    return lines[:first] + lines[first::3]  # a third of the samples: still decodable


def _log_ok(log):
    assert log.n_cycles >= 1
    _finite(log.t, log.theta2, log.theta4, log.theta_out, log.link_force, log.output_torque,
            log.omega2, log.omega_out, [log.rpm, log.brake_torque, log.speed_ratio])


@SETTINGS
@given(data=st.data())
def test_processed_logs(tmp_path_factory, processed_lines, data):
    log = _check(bcvt.read_log, tmp_path_factory.mktemp("p") / "cycles.csv",
                 data.draw(damaged(processed_lines, ",")))
    if log is not None:
        _log_ok(log)


@SETTINGS
@given(data=st.data())
def test_raw_logs(tmp_path_factory, raw_lines, data):
    rig = bcvt.load_rig(DATA / "logs" / "true_params.toml")
    log = _check(lambda path: bcvt.read_log(path, params=rig[0], rig=rig[1]),
                 tmp_path_factory.mktemp("r") / "raw.txt", data.draw(damaged(raw_lines, "\t")))
    if log is not None:
        _log_ok(log)

"""Faults: signals at any moment, outputs that land together or not at all."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from bcvt_jax._io import atomic_write, outputs_together

BCVT = [sys.executable, "-c", "import sys, _bcvt_main; sys.exit(_bcvt_main.main())"]


@pytest.mark.parametrize("sig, delay", [(signal.SIGINT, 0.2), (signal.SIGINT, 1.5),
                                        (signal.SIGINT, 4.0), (signal.SIGTERM, 4.0)],
                         ids=["SIGINT-importing", "SIGINT-starting", "SIGINT-compiling",
                              "SIGTERM-compiling"])
def test_a_signal_at_any_moment_ends_the_run_cleanly(tmp_path, sig, delay):
    """A real ``bcvt`` run with an empty cache, interrupted while it imports, while
    it sets up and while it compiles: exit 128 + signal, one line, and neither
    the output nor a temporary file (outputs or cache) is left."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    out.mkdir()
    proc = subprocess.Popen(
        [*BCVT, "simulate", "--rpm", "300", "--torque", "2.5", "--out", str(out / "s.csv")],
        env=dict(os.environ, BCVT_CACHE_DIR=str(cache)), stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True,
        # as from a terminal, whatever started the tests: a shell starts background jobs
        # with SIGINT ignored, and a child keeps that (so bcvt rightly does too)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    proc.send_signal(sig)
    sent = time.perf_counter()
    err = proc.communicate(timeout=60)[1]
    waited = time.perf_counter() - sent
    assert proc.returncode == 128 + sig, err
    word = "interrupted" if sig == signal.SIGINT else "terminated"
    assert err.strip().splitlines() == [f"bcvt: {word}"]
    assert waited < 5, f"took {waited:.1f} s to stop"
    assert list(out.iterdir()) == [] and list(tmp_path.rglob("*.tmp")) == []


def test_a_signal_while_writing_leaves_no_file(tmp_path):
    """Interrupted between the table and the figure: neither lands, no temporary file."""
    script = textwrap.dedent(f"""
        import os, signal, time, _bcvt_main
        _bcvt_main.exit_on_signals()
        from bcvt_jax._io import atomic_write, outputs_together
        with outputs_together():
            atomic_write({str(tmp_path / "table.csv")!r}, "a,b\\n1,2\\n")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)
            atomic_write({str(tmp_path / "figure.png")!r}, b"png")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 143 and proc.stderr.strip() == "bcvt: terminated"
    assert list(tmp_path.iterdir()) == []


def test_outputs_land_together_or_not_at_all(tmp_path):
    (tmp_path / "afile").write_text("a file where a folder is needed\n")
    table, figure = tmp_path / "t.csv", tmp_path / "f.png"
    with pytest.raises(OSError):
        with outputs_together():
            atomic_write(table, "x\n")
            atomic_write(tmp_path / "afile" / "f.png", b"cannot land")
    assert [p.name for p in tmp_path.iterdir()] == ["afile"]
    (tmp_path / "afile").unlink()
    with outputs_together():
        atomic_write(table, "x\n")
        assert not table.exists()  # held until the block ends
        atomic_write(figure, b"png")
    assert table.read_text() == "x\n" and figure.read_bytes() == b"png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "t.csv"]

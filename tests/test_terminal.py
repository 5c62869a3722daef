"""The design iterations on a terminal (one live line, with an estimate of what is left) and in a
log (one plain line per iteration)."""

import fcntl
import os
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest
from conftest import beam_toml

from deto_lammps.runtime.terminal import iterations_left, iterations_left_by_trend

ROOT = Path(__file__).resolve().parents[1]
ANSI = re.compile(rb"\x1b\[[0-9;?]*[A-Za-z]")
PLAIN = re.compile(r"^it +\d+  c = \d\.\d{6}e[-+]\d\d J  V = \d\.\d{4}  max\|dchi\| = \d\.\d{4}  "
                   r"min_it = +\d+  \d+\.\d\d s$")


def _brute_force(last: float, ratio: float, tol: float) -> int:
    k = 0
    while last * ratio**k > tol:
        k += 1
    return k


@pytest.mark.parametrize("first,ratio,n,tol", [(0.5, 0.8, 12, 1e-2), (0.2, 0.5, 4, 1e-4), (0.1, 0.95, 30, 1e-3)])
def test_a_geometric_decay_gives_the_exact_remaining_count(first, ratio, n, tol):
    changes = [first * ratio**i for i in range(n)]
    assert iterations_left_by_trend(changes, tol) == _brute_force(changes[-1], ratio, tol)


def test_an_exact_meeting_of_the_tolerance_is_not_rounded_up():
    assert iterations_left_by_trend([0.64, 0.32, 0.16, 0.08], 0.01) == 3  # 0.08 / 2^3 = 0.01 <= tol


def test_only_the_recent_trend_counts():
    # a plateau at the move limit, then a decay by halves: the fit sees the decay alone
    changes = [0.2] * 30 + [0.2 * 0.5**i for i in range(1, 11)]
    assert iterations_left_by_trend(changes, 1e-6, window=10) == _brute_force(changes[-1], 0.5, 1e-6)


@pytest.mark.parametrize("changes", [[0.1, 0.1, 0.1, 0.1], [0.01, 0.02, 0.04], [0.5, 0.1]])
def test_no_trend_without_a_decrease(changes):
    assert iterations_left_by_trend(changes, 1e-3) is None


def test_below_the_tolerance_nothing_is_left():
    assert iterations_left_by_trend([0.4, 0.2, 0.1, 0.001], 0.5) == 0
    assert iterations_left_by_trend([0.1, 0.05, 0.2, 0.009], 0.01) == 0  # the last meets tol, the fit does not
    assert iterations_left_by_trend([0.0, 0.0, 0.0], 1e-3) == 0
    assert iterations_left([0.1, 0.05, 0.2, 0.009], 0.01, iteration=4, cap=100) == (0, "trend")


def test_the_sooner_of_the_trend_and_the_cap():
    changes = [0.5 * 0.8**i for i in range(12)]  # 0.0429 now: 7 more iterations to 1e-2
    assert iterations_left(changes, 1e-2, iteration=12, cap=100) == (7, "trend")
    assert iterations_left(changes, 1e-2, iteration=95, cap=100) == (5, "cap")
    assert iterations_left([0.1] * 5, 1e-2, iteration=5, cap=100) == (95, "cap")  # a plateau: the cap


@pytest.fixture
def tiny_case(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(beam_toml(16, 6, name="tiny", optimizer={"max_iterations": 6}, output={"pictures": False}))
    return path


def _environment(**extra):
    return dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", **extra)


def _run_on_a_terminal(args: list[str]) -> tuple[int, bytes]:
    """``deto ARGS`` with stdout and stderr on a pseudo-terminal of 160 columns: (status, output)."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))
    process = subprocess.Popen([sys.executable, "-m", "deto_lammps.cli", *args], stdin=slave, stdout=slave,
                               stderr=slave, env=_environment(TERM="xterm-256color"), close_fds=True)
    os.close(slave)
    output = b""
    while True:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the other end closed (Linux: EIO)
                break
            if not data:
                break
            output += data
        elif process.poll() is not None:
            break
    os.close(master)
    return process.wait(timeout=60), output


def test_on_a_terminal_one_live_line_that_ends_before_the_summary(tiny_case, tmp_path):
    status, output = _run_on_a_terminal(["run", str(tiny_case), "--out", str(tmp_path / "run")])
    assert status == 1, output[-2000:]  # 6 iterations do not converge the beam
    assert b"\x1b[2K" in output and b"\r" in output  # redrawn in place: erase the line, back to its start
    text = ANSI.sub(b"", output).decode()
    frames = re.split(r"[\r\n]+", text)
    last = [f for f in frames if "it 6/6" in f]
    assert last, text[-2000:]
    for field in ("c = ", " J", "max|dchi| = ", "(tol 0.004)", "it/s", "finished"):
        assert field in last[-1], last[-1]
    assert any(re.search(r"~\d+ it left \((iteration cap|trend of max\|dchi\| to tol)\)", f) for f in frames), text
    assert not PLAIN.search(text.replace("\r", "\n"))  # no plain per-iteration lines on a terminal
    # the live line ended: the summary starts a line of its own
    assert re.search(r"(^|\n)deto: tiny did NOT converge after 6 iterations", text.replace("\r\n", "\n")), text


def test_piped_the_plain_line_per_iteration(tiny_case, tmp_path):
    done = subprocess.run([sys.executable, "-m", "deto_lammps.cli", "run", str(tiny_case), "--out",
                           str(tmp_path / "run")], capture_output=True, text=True, env=_environment())
    assert done.returncode == 1, done.stderr
    lines = [line for line in done.stdout.splitlines() if line.startswith("it ")]
    assert len(lines) == 6 and all(PLAIN.match(line) for line in lines), done.stdout
    assert "\x1b" not in done.stdout + done.stderr


def test_quiet_on_a_terminal_prints_no_iterations(tiny_case, tmp_path):
    status, output = _run_on_a_terminal(["run", str(tiny_case), "--out", str(tmp_path / "run"), "--quiet"])
    assert status == 1
    assert b"it 6/6" not in output and b"\x1b[2K" not in output

"""Progress bars on a terminal (a real pseudo-terminal as stderr), silence otherwise;
``replay --plot`` draws the path and the heading, PNG or SVG by the extension."""

from __future__ import annotations

import fcntl
import os
import pty
import struct
import subprocess
import sys
import termios
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import run_trimouse
from figures import assert_figure


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("progress")
    result = run_trimouse("simulate", "spin", "--out", run)
    assert result.returncode == 0, result.stderr
    return run


def _on_a_terminal(*args: str | Path) -> tuple[int, str]:
    """The command with stderr on a pseudo-terminal: (exit status, what the terminal got)."""
    main, secondary = pty.openpty()
    # a terminal 100 columns wide (a fresh pseudo-terminal has none, and tqdm fits the bar)
    fcntl.ioctl(secondary, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "trimouse", *map(str, args)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=secondary)  # fmt: skip
    os.close(secondary)
    screen = b""
    while True:
        try:
            data = os.read(main, 4096)
        except OSError:  # EIO: the command closed the terminal
            break
        if not data:
            break
        screen += data
    os.close(main)
    return proc.wait(timeout=300), screen.decode("utf-8", "replace")


def test_replay_shows_a_bar_over_the_logs_seconds_on_a_terminal(run: Path) -> None:
    status, screen = _on_a_terminal("replay", run / "reports.csv", "--params",
                                    run / "params.toml", "--out", run / "tty.tum")  # fmt: skip
    assert status == 0, screen
    assert "replay: 100%" in screen and "s/s" in screen  # the whole log, in log seconds


def test_tune_gate_shows_a_bar_over_its_settings_on_a_terminal(run: Path) -> None:
    status, screen = _on_a_terminal("tune-gate", run / "reports.csv", "--params",
                                    run / "params.toml", "--pfa", "1e-3")  # fmt: skip
    assert status == 0, screen
    assert "tune-gate: 100%" in screen and "1/1" in screen


def test_replay_plot_draws_path_and_heading_and_no_bar_off_a_terminal(
    run: Path, tmp_path: Path
) -> None:
    plot = tmp_path / "run.svg"
    result = run_trimouse("replay", run / "reports.csv", "--params", run / "params.toml",
                          "--out", tmp_path / "run.tum", "--plot", plot)  # fmt: skip
    assert result.returncode == 0, result.stderr
    # stderr a pipe: the summary line alone, no bar
    frames = len((tmp_path / "run.tum").read_text().splitlines())
    assert result.stderr.startswith(f"{frames} frames") and len(result.stderr.splitlines()) == 1
    assert "\r" not in result.stderr
    svg = ET.parse(plot)
    texts = {"".join(e.itertext()) for e in svg.iter() if e.tag.endswith("text")}
    assert {"x (m)", "y (m)", "t (s)", "heading φ (deg)"} <= texts
    assert len([e for e in svg.iter() if e.tag.endswith("path")]) > 10
    assert_figure(plot, ["x (m)", "y (m)", "t (s)", "heading φ (deg)"])  # and run.png beside


def test_a_png_plot_is_a_png(tmp_path: Path) -> None:
    from trimouse.trajectory_plot import plot_paths

    tum = tmp_path / "a.tum"
    tum.write_text("0 0 0 0 0 0 0 1\n1 0.5 0.1 0 0 0 0.1 0.995\n")
    plot_paths(tmp_path / "a.PNG", [("a", tum)])
    assert (tmp_path / "a.PNG").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_plot_refuses_other_formats_before_replaying(run: Path, tmp_path: Path) -> None:
    result = run_trimouse("replay", run / "reports.csv", "--params", run / "params.toml",
                          "--out", tmp_path / "run.tum", "--plot", tmp_path / "run.jpg")
    assert result.returncode == 2
    assert result.stderr == f"trimouse replay: --plot: {tmp_path / 'run.jpg'}: not .png or .svg\n"
    assert list(tmp_path.iterdir()) == []

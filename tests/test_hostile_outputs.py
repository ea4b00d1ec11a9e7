"""Outputs that would harm files are refused before any work; streams are written
through; outputs respect the umask; SIGTERM cleans up as SIGINT does; error lines are one
line with quoted values cut short; a bug is reported in one line saying where.

Everything runs the real command in a subprocess on real files (and real signals).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import run_trimouse
from hil.prerequisites import missing_prerequisite, unreachable_interpreter
from trimouse.estimator.params import nominal
from trimouse.estimator.params_toml import save_params

ROWS = "t,sensor,dx,dy\n0.001,1,3,-2\n0.002,2,0,1\n0.003,3,1,1\n"


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    log = tmp_path / "reports.csv"
    log.write_text(ROWS)
    params = tmp_path / "params.toml"
    save_params(params, nominal(60.0, 400.0))
    manifest = tmp_path / "manifest.toml"
    manifest.write_text(
        'params = "params.toml"\n\n[[run]]\nfile = "reports.csv"\nkind = "translation"\n'
        "distance_mm = 1000.0\ndirection_deg = 0.0\n"
    )
    return {"log": log, "params": params, "manifest": manifest, "dir": tmp_path}


def snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in directory.iterdir() if p.is_file()}


def assert_one_line_refusal(result: subprocess.CompletedProcess, *words: str) -> str:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


# -- an output that names an input or another output ---------------------------------------

SAME_FILE_CASES = {
    "replay --out is the log": (
        ["replay", "{log}", "--params", "{params}", "--out", "{log}"], "--out", "LOG"),
    "replay --out is the params": (
        ["replay", "{log}", "--params", "{params}", "--out", "{params}"], "--out", "--params"),
    "replay --covariance is the log": (
        ["replay", "{log}", "--params", "{params}", "--out", "{dir}/t.tum",
         "--covariance", "{log}"], "--covariance", "LOG"),
    "replay --gate-log is --out": (
        ["replay", "{log}", "--params", "{params}", "--out", "{dir}/t.tum",
         "--gate-log", "{dir}/./t.tum"], "--gate-log", "--out"),
    "replay --out is a symlink to the log": (
        ["replay", "{log}", "--params", "{params}", "--out", "{dir}/link.csv"], "--out", "LOG"),
    "replay --out is a hard link to the params": (
        ["replay", "{log}", "--params", "{params}", "--out", "{dir}/hard.toml"],
        "--out", "--params"),
    "convert --out is the recording": (["convert", "{log}", "--out", "{log}"], "--out", "REC"),
    "calibrate --out is the manifest": (
        ["calibrate", "{manifest}", "--out", "{manifest}"], "--out", "MANIFEST"),
    "calibrate --out is a run's log": (
        ["calibrate", "{manifest}", "--out", "{log}"], "--out", "run"),
    "simulate --out holds its --params": (
        ["simulate", "straight", "--params", "{params}", "--out", "{dir}"], "--out", "--params"),
    "tune-gate --csv is the log": (
        ["tune-gate", "{log}", "--params", "{params}", "--csv", "{log}"], "--csv", "LOG"),
    "record --out is the mapping": (
        ["record", "--mapping", "{params}", "--out", "{params}"], "--out", "--mapping"),
    "live --record is --out": (
        ["live", "--simulate", "straight", "--out", "{dir}/t.tum", "--record", "{dir}/t.tum"],
        "--record", "--out"),
    "params rounding --out is its --params": (
        ["params", "rounding", "{log}", "--params", "{params}", "--out", "{params}"],
        "--out", "--params"),
    "umbmark --plot is the run": (
        ["umbmark", "{log}", "--params", "{params}", "--plot", "{log}"], "--plot", "RUN"),
}


@pytest.mark.parametrize("case", sorted(SAME_FILE_CASES))
def test_output_naming_an_input_or_another_output_is_refused_before_work(case, files):
    argv, flag, other = SAME_FILE_CASES[case]
    (files["dir"] / "link.csv").symlink_to(files["log"])
    os.link(files["params"], files["dir"] / "hard.toml")
    before = snapshot(files["dir"])
    result = run_trimouse(*(a.format(**files) for a in argv))
    assert_one_line_refusal(result, flag, other)
    assert snapshot(files["dir"]) == before  # nothing written, nothing touched
    assert (files["dir"] / "link.csv").is_symlink()


def test_recording_converted_onto_itself_is_kept(tmp_path):
    from test_recording import scripted_session

    rec = tmp_path / "run.mcap"
    scripted_session(rec, rounds=50)
    data = rec.read_bytes()
    result = run_trimouse("convert", rec, "--out", rec)
    assert_one_line_refusal(result, "--out", "REC")
    assert rec.read_bytes() == data


# -- paths that are not regular files, directories, parents ---------------------------------

def test_dev_null_is_a_sink_and_stays_a_device(files):
    result = run_trimouse("replay", files["log"], "--params", files["params"], "--method",
                          "ekf", "--out", "/dev/null", "--gate-log", "/dev/null",
                          "--covariance", "/dev/null")
    assert result.returncode == 0, result.stderr
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert not [p for p in Path("/dev").iterdir() if p.name.startswith(".null.")]


def test_fifo_is_written_through_not_replaced(tmp_path):
    fifo = tmp_path / "params.fifo"
    os.mkfifo(fifo)
    received: list[str] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_text()))
    reader.start()
    result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                          "--out", fifo, timeout=60)
    reader.join(60)
    assert result.returncode == 0, result.stderr
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert "[[sensor]]" in received[0]


def test_socket_output_is_refused(tmp_path):
    path = tmp_path / "s.sock"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(path))
        result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                              "--out", path)
    assert_one_line_refusal(result, "--out", "socket")
    assert stat.S_ISSOCK(os.stat(path).st_mode)


def test_directory_output_is_refused(files):
    result = run_trimouse("replay", files["log"], "--params", files["params"],
                          "--out", files["dir"])
    assert_one_line_refusal(result, "--out", "directory")


def test_output_below_a_file_is_refused_before_the_log_is_read(files):
    # GIVEN a log whose last row is bad: read, it would be refused for that row
    files["log"].write_text(ROWS + "0.004,1,x,0\n")
    result = run_trimouse("replay", files["log"], "--params", files["params"],
                          "--out", files["params"] / "t.tum")
    # THEN the output is what is refused, before the log is read
    line = assert_one_line_refusal(result, "--out", "not a directory")
    assert "dx" not in line


def test_output_directory_that_is_a_file_is_refused(files):
    result = run_trimouse("simulate", "straight", "--out", files["log"])
    assert_one_line_refusal(result, "--out", "not a directory")


def test_missing_parent_folders_are_made(tmp_path):
    out = tmp_path / "new" / "sub" / "p.toml"
    result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                          "--out", out)
    assert result.returncode == 0, result.stderr
    assert out.is_file()


# -- modes -----------------------------------------------------------------------------------

@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_outputs_respect_the_umask(tmp_path, umask, mode):
    out = tmp_path / "p.toml"
    result = subprocess.run(
        [sys.executable, "-m", "trimouse", "params", "nominal", "--radius-mm", "60",
         "--cpi", "400", "--out", str(out)], capture_output=True, text=True, umask=umask,
    )
    assert result.returncode == 0, result.stderr
    assert stat.S_IMODE(out.stat().st_mode) == mode


def test_replaced_output_keeps_its_mode_and_symlink(tmp_path):
    real = tmp_path / "real.toml"
    real.write_text("old\n")
    real.chmod(0o640)
    link = tmp_path / "link.toml"
    link.symlink_to(real)
    result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                          "--out", link)
    assert result.returncode == 0, result.stderr
    assert link.is_symlink()
    assert "[[sensor]]" in real.read_text()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640


# -- interruption ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """About 200 s of three mice at 1 kHz (12 MB): a replay is mid-write for a while."""
    folder = tmp_path_factory.mktemp("long")
    rows = [f"{k / 3000:.6f},{1 + k % 3},{1 + k % 4},{k % 3 - 1}" for k in range(1, 600_001)]
    log = folder / "long.csv"
    log.write_text("t,sensor,dx,dy\n" + "\n".join(rows) + "\n")
    params = folder / "params.toml"
    save_params(params, nominal(60.0, 400.0))
    return log, params


def part_files(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.endswith(".part")]


def start_and_wait_for_part(argv: list, folder: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "trimouse", *map(str, argv)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while not part_files(folder):  # the command is writing its outputs
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.005)
    return proc


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_mid_write_removes_temporaries_and_keeps_earlier_output(
    tmp_path, long_log, sig, status
):
    log, params = long_log
    out = tmp_path / "traj.tum"
    out.write_text("earlier complete output\n")
    proc = start_and_wait_for_part(
        ["replay", log, "--params", params, "--out", out, "--gate-log", tmp_path / "g.jsonl"],
        tmp_path,
    )
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr, stderr
    assert part_files(tmp_path) == [], stderr
    assert out.read_text() == "earlier complete output\n"
    assert not (tmp_path / "g.jsonl").exists()


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(c) for c in text.split()]


def _gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status  # exited, not yet reaped by its new parent


def test_sigterm_to_a_replay_with_worker_processes_leaves_no_temporaries(tmp_path, long_log):
    log, params = long_log
    logs = []
    for name in ("a", "b", "c"):
        logs.append(tmp_path / f"{name}.csv")
        os.link(log, logs[-1])
    out = tmp_path / "out"
    out.mkdir()
    (out / "c.tum").write_text("earlier\n")
    proc = start_and_wait_for_part(
        ["replay", *logs, "--params", params, "--out", out, "--jobs", "2"], out
    )
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)  # to the parent alone
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr, stderr
    for pid in workers:
        while not _gone(pid):  # each worker exits after removing its temporaries
            time.sleep(0.01)
    assert part_files(out) == [], stderr
    assert (out / "c.tum").read_text() == "earlier\n", stderr


# -- messages --------------------------------------------------------------------------------

def test_a_huge_field_is_quoted_cut_short(tmp_path, files):
    log = tmp_path / "huge.csv"
    log.write_text("t,sensor,dx,dy\n0.001,1," + "9x" * 100_000 + ",0\n")
    result = run_trimouse("replay", log, "--params", files["params"], "--out",
                          tmp_path / "t.tum")
    line = assert_one_line_refusal(result, f"{log}:2:", "dx")
    assert len(line) < 300
    assert "200002 characters" in line  # the field and its quotes


def test_a_huge_value_in_the_params_is_quoted_cut_short(tmp_path, files):
    text = files["params"].read_text().replace("x_mm = ", 'x_mm = "' + "a" * 50_000 + '"#', 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    result = run_trimouse("replay", files["log"], "--params", bad, "--out", tmp_path / "t.tum")
    line = assert_one_line_refusal(result, str(bad))
    assert len(line) < 300


def test_a_truncated_recording_replays_with_one_warning(tmp_path, files):
    from test_recording import scripted_session

    full = tmp_path / "full.mcap"
    scripted_session(full, rounds=300, chunk_size=2048)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size * 2 // 3])
    result = run_trimouse("replay", cut, "--params", files["params"], "--method", "thesis",
                          "--out", tmp_path / "t.tum")
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "cut short" in warnings[0], result.stderr
    assert (tmp_path / "t.tum").read_text().count("\n") > 0


BUG = (
    "import sys, trimouse.cmd_params as c\n"
    "def broken(*a, **k):\n    return 1 / 0\n"
    "c.nominal = broken\n"
    "from trimouse.cli import main\n"
    "sys.exit(main(['params', 'nominal', '--radius-mm', '60', '--cpi', '400']))\n"
)


def test_an_internal_error_is_one_line_saying_where(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "TRIMOUSE_DEBUG"}
    result = subprocess.run([sys.executable, "-c", BUG], capture_output=True, text=True,
                            env=env)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "ZeroDivisionError" in lines[0]
    assert "trimouse/cmd_params.py:" in lines[0]  # the innermost frame of ours
    assert "bug" in lines[0] and "TRIMOUSE_DEBUG=1" in lines[0]


def test_trimouse_debug_shows_the_traceback(tmp_path):
    env = {**os.environ, "TRIMOUSE_DEBUG": "1"}
    result = subprocess.run([sys.executable, "-c", BUG], capture_output=True, text=True,
                            env=env)
    assert result.returncode == 1
    assert "Traceback" in result.stderr and "ZeroDivisionError" in result.stderr


def test_a_full_disk_is_one_line_not_a_bug():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                          "--out", "/dev/full")
    assert_one_line_refusal(result, "/dev/full", "No space left on device")


# -- the HIL rig's interpreter ---------------------------------------------------------------

def test_rig_names_an_interpreter_the_guest_cannot_see():
    why = unreachable_interpreter("/tmp/elsewhere/venv/bin/python")
    assert why is not None and "/tmp/elsewhere/venv/bin/python" in why and "tmpfs" in why
    assert "absolute" in unreachable_interpreter("venv/bin/python")
    assert "/run/x/bin/python" in missing_prerequisite("/run/x/bin/python")
    assert "cannot import" in unreachable_interpreter(shutil.which("false") or "/bin/false")


def test_rig_tests_skip_saying_which_interpreter_is_missing():
    env = {**os.environ, "TRIMOUSE_HIL_PYTHON": "/tmp/elsewhere/venv/bin/python"}
    result = subprocess.run(
        [sys.executable, "-m", "pytest", str(Path(__file__).parent / "test_hil_devices.py"), "-q",
         "-rs", "-k", "three_mice", "-p", "no:cacheprovider"],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    skipped = [line for line in result.stdout.splitlines() if line.startswith("SKIPPED")]
    assert len(skipped) == 1, result.stdout
    assert "/tmp/elsewhere/venv/bin/python" in skipped[0] and "tmpfs" in skipped[0]

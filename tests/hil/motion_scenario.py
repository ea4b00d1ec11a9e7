"""The motion run's guest boot: the simulated motion (:mod:`hil.motion_plan`) played into
the guest's three mice while the real ``trimouse live`` runs there, twice: ``clean``, every
report injected, and ``unplug``, one mouse unplugged and plugged back. One boot for both
(a boot costs 10-30 s under TCG); :func:`run_motion_scenario` returns what they did, and
:mod:`hil.motion_analysis` reads the runs back.
"""

from __future__ import annotations

import pickle
import time
from pathlib import Path

from trimouse.devices.simulator import SimulationResult
from trimouse.estimator.params_toml import save_params
from trimouse.estimator.records import Report

from .guest import Guest, mouse_properties
from .guest_files import wait_for_text, write_mapping
from .injection import Mice
from .motion_plan import (
    GONE_MOUSE,
    GONE_SENSOR,
    METHOD,
    REPLUG_AT_S,
    UNPLUG_AT_S,
    motion,
    play_reports,
    slowed_params,
    slowed_reports,
)
from .prerequisites import guest_python
from .timeline import PlayReport, PlayUnplug, play

PY = guest_python()  # the interpreter running these tests, in the guest too
RUNS: tuple[tuple[str, PlayUnplug | None], ...] = (
    ("clean", None),
    ("unplug", (GONE_MOUSE, UNPLUG_AT_S, REPLUG_AT_S)),
)

# Guest processes run with numba's cache in the (writable) workdir: the guest sees the
# checkout read-only, where the EKF kernels' ``@njit(cache=True)`` cannot write its cache.
LAUNCH = (
    "import os, runpy, sys; os.environ['NUMBA_CACHE_DIR'] = sys.argv.pop(1); "
    "runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)"
)
# ... and compiled (that cache filled) before the motion, by the estimator on a few reports
# on the streaming path, the live pipeline's: under TCG the JIT compile takes long enough
# to fall inside the first run otherwise
WARM = """
import os, pickle, sys
os.environ['NUMBA_CACHE_DIR'] = sys.argv[1]
from trimouse.devices.source import SourceBase
from trimouse.estimator.factory import default_gate
from trimouse.estimator.method_types import Method
from trimouse.pipeline import stream_steps
reports, params, method = pickle.load(open(sys.argv[2], 'rb'))
class Source(SourceBase):
    def __iter__(self):
        return iter(reports)
method = Method(method)
print(sum(1 for _ in stream_steps(Source(), params, method, default_gate(method))))
from trimouse.live import warm_up_estimator
warm_up_estimator(params, method, default_gate(method))  # what `live` warms: the alarm path
"""


def run_motion_scenario(work: Path) -> dict:
    """Simulate the motion, boot once, warm numba's cache, play both runs; returns per run
    its PlayLog, exit status and stderr, and the simulation (``result``)."""
    result = motion()
    r: dict = {"result": result}
    reports = _write_inputs(work, result)
    played = play_reports(reports)
    t0 = time.monotonic()
    with Guest(work) as guest:
        mice = Mice(guest.qmp, guest.agent)
        r["boot_s"] = guest.boot_s
        r["index"] = mice.map_indexes()
        r["warm_s"] = _warm_numba(guest, work)
        for name, unplug in RUNS:
            r[name] = _live_run(guest, mice, work, name, played, unplug)
    r["total_s"] = time.monotonic() - t0 - r["warm_s"]
    return r


def _write_inputs(work: Path, result: SimulationResult) -> list[Report]:
    """The mapping, the slowed parameters and the warm-up's reports in ``work``; returns the
    slowed reports."""
    write_mapping(work / "mapping.toml")
    save_params(work / "params.toml", slowed_params(result), comment="HIL motion, slow motion")
    reports = slowed_reports(result)
    (work / "numba").mkdir(exist_ok=True)
    with open(work / "warm.pkl", "wb") as f:
        pickle.dump((reports[:300], slowed_params(result), METHOD.value), f)
    return reports


WARM_TIMEOUT_S = 1200


def _warm_numba(guest: Guest, work: Path) -> float:
    """Compile the estimator's kernels into the workdir's numba cache; the seconds it took."""
    t_warm = time.monotonic()
    warm = [PY, "-c", WARM, str(work / "numba"), str(work / "warm.pkl")]
    guest.agent.call("spawn", name="warm", argv=warm)
    # every kernel compiled from nothing under software emulation: 6-10 minutes
    rc = guest.agent.call("wait", timeout_s=WARM_TIMEOUT_S + 20, name="warm",
                          timeout=WARM_TIMEOUT_S)["rc"]
    assert rc == 0, (f"rc {rc}: " + (work / "warm.err").read_text(errors="replace")[-2000:])
    return time.monotonic() - t_warm


def _live_run(
    guest: Guest,
    mice: Mice,
    work: Path,
    name: str,
    played: list[PlayReport],
    unplug: PlayUnplug | None,
) -> dict:
    """``trimouse live`` recording ``<name>.mcap`` and writing ``<name>.tum`` while the
    motion plays, stopped by SIGTERM a second after it."""
    err = work / f"{name}.err"
    argv = [PY, "-c", LAUNCH, str(work / "numba"), "trimouse", "live"]
    argv += ["--params", str(work / "params.toml")]
    argv += ["--mapping", str(work / "mapping.toml"), "--method", METHOD.value]
    argv += ["--record", str(work / f"{name}.mcap"), "--out", str(work / f"{name}.tum")]
    argv += ["--pose-rate", "1000"]
    guest.agent.call("spawn", name=name, argv=argv, stamp=True)
    wait_for_text(err, "] mice ", 120)
    back = _Back(guest, err)
    log = play(mice, played, unplug=unplug, back=back)
    time.sleep(1.0)
    guest.agent.call("signal", name=name, sig="SIGTERM")
    rc = guest.agent.call("wait", name=name, timeout=60)["rc"]
    run = {"log": log, "rc": rc, "err": err.read_text(errors="replace")}
    if back.request is not None:
        run["appeared"] = guest.agent.wait_reply(back.request, 60)
    return run


class _Back:
    """Whether the guest's ``trimouse live`` has the replugged mouse back (its status line
    says so). Asked first right after the replug: the guest agent is then asked too to
    note when the mouse's node appears in the guest (``await_mouse``), so that trimouse's
    own re-attach time can be told from the guest's enumeration."""

    def __init__(self, guest: Guest, err: Path) -> None:
        self.guest, self.err = guest, err
        self.request: int | None = None

    def __call__(self, mouse: str) -> bool:
        if self.request is None:
            uniq = mouse_properties(mouse)["serial"]  # as the rig plugs it back
            self.request = self.guest.agent.send("await_mouse", uniq=uniq, timeout=60)
        return f"sensor {GONE_SENSOR} back" in self.err.read_text(errors="replace")

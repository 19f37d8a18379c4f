"""The live runtime over OPC UA gives the offline closed loop's log (tcu_lib.live.runtime, lockstep mode).

10 simulated minutes of the PI and of the NN-MPC on the served simulator in lockstep mode (the plant steps
when the client has written its commands), against :func:`tcu_lib.study.experiments.run` on a plant of the
same seed, with the same controller, monitor and delay:

* the PI: every column both logs have is equal bit for bit (the offline log also holds the plant's hidden
  truths, which a unit does not publish);
* the NN-MPC: the same, except the wall times ``solve_time`` and ``ipopt_time``, which differ from run to
  run. Tolerance 0 on everything else, on the condition (checked) that no solve came near a time limit:
  wall times enter the MPC's decisions only through the 3 s budget and its rule to skip a second start after
  half of ``max_wall_time`` (1.25 s), and the solves here take tens of milliseconds.

Every server is stopped at the end; each scenario is bounded by a timeout.
"""

from __future__ import annotations

import asyncio
import io

import numpy as np
import pandas as pd
import pytest

from tcu_lib import paths
from tcu_lib.live.controllers import build, pi_gains
from tcu_lib.live.loopback import ServerThread, free_port, make_pki
from tcu_lib.live.opcua_unit import ClientSettings, OpcUaUnit
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.security import Account, hash_password
from tcu_lib.live.server import ServerSettings
from tcu_lib.live.sim import SimSettings
from tcu_lib.loop.references import Steps
from tcu_lib.plant import TCUPlant
from tcu_lib.study import experiments as ex

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

PROFILE = Steps((0.0, 240.0, 480.0), (50.0, 58.0, 46.0), 600.0)
SEED = 7
USER, PASSWORD = "operator", "a test password"
#: Wall times: the only columns of an MPC's log that may differ between two runs.
WALL_TIMES = {"solve_time", "ipopt_time"}
TRUTHS = set(TCUPlant().truth)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


def accounts():
    return [Account(USER, "operator", hash_password(PASSWORD, iterations=1000))]


@pytest.fixture(scope="module")
def served(pki):
    """One server thread for the module; each run resets it to a fresh unit of the seed."""
    with ServerThread(SimSettings(lockstep=True), accounts(), ServerSettings(port=free_port(),
                                                                             pki=pki.folder)) \
            as thread:
        yield thread


def gains():
    return pi_gains(paths.ROOT / "data")


async def live_run(name: str, served, pki, actuation: str = "binary", profile=PROFILE):
    controller, monitor = build(name, paths.ROOT / "models", *gains())
    await asyncio.to_thread(served.reset, SimSettings(lockstep=True, seed=SEED, T0=profile.levels[0]))
    unit = OpcUaUnit(ClientSettings(served.endpoint, USER, PASSWORD, pki.folder, lockstep=True,
                                    actuation=actuation))
    live = LiveRun(unit, controller, profile, RunSettings(lockstep=True, progress_s=None), monitor=monitor,
                   out=io.StringIO())
    log = await live.run()
    assert served.server.unit.commands == {"heater_command": 0, "valve_command": 0}  # left safe
    assert served.server.unit.duties == {"heater_duty": 0.0, "valve_duty": 0.0}
    return log, live.stats


def offline_run(name: str, profile=PROFILE) -> pd.DataFrame:
    controller, monitor = build(name, paths.ROOT / "models", *gains())
    return ex.run(controller, profile, SEED, monitor=monitor)


def differing(live: pd.DataFrame, offline: pd.DataFrame, columns) -> list[str]:
    out = []
    for c in columns:
        a, b = live[c].to_numpy(), offline[c].to_numpy()
        if a.dtype.kind in "biuf" and b.dtype.kind in "biuf":
            same = np.array_equal(a.astype(float), b.astype(float), equal_nan=True)
        else:
            same = bool((a == b).all())
        if not same:
            out.append(c)
    return out


def check_equal(live: pd.DataFrame, offline: pd.DataFrame, allowed: set[str],
                modulated: frozenset[str] = frozenset(), duration: float = PROFILE.duration):
    assert len(live) == len(offline) == duration
    live_only = set(live.columns) - set(offline.columns)
    assert live_only <= {"age_s", "live_safe", "unit_interlock", "unit_mode", "out_heat", "out_cool"}
    # a unit does not publish the plant's truths (nor, modulating itself, the commands)
    assert set(offline.columns) - set(live.columns) == TRUTHS | modulated
    common = [c for c in live.columns if c in offline.columns]
    assert {"t", "r", "T_feed", "T_return", "u_heat", "u_cool", "fallback", "alarm", "event"} <= set(common)
    assert differing(live, offline, common) == sorted(allowed & set(common), key=common.index)
    assert (live.live_safe == 0).all() and (live.age_s == 0.0).all()


def run(coro, timeout_s: float):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_pi_over_opc_ua_is_the_offline_loop_bit_for_bit(served, pki):
    live, stats = run(live_run("pi", served, pki), 180)
    offline = offline_run("pi")
    check_equal(live, offline, set())
    assert stats["trips"] == 0 and stats["ticks"] == 600
    assert (live.ud_heat.sum(), live.u_heat.max()) == (offline.ud_heat.sum(), offline.u_heat.max()) and \
        live.ud_heat.sum() > 50  # the PI heated: the test is not of an idle unit


def test_the_unit_s_own_modulation_is_the_same_loop(served, pki):
    """With analog duties the served unit runs the study's DeltaModulator: the same plant inputs, read back
    one second later (the outputs over the past second). Five minutes, with one step."""
    short = Steps((0.0, 120.0), (50.0, 56.0), 300.0)
    live, _ = run(live_run("pi", served, pki, actuation="analog", profile=short), 180)
    offline = offline_run("pi", short)
    check_equal(live, offline, set(), modulated={"ud_heat", "ud_cool"}, duration=short.duration)
    np.testing.assert_array_equal(live.out_heat.to_numpy()[1:], offline.ud_heat.to_numpy()[:-1])
    np.testing.assert_array_equal(live.out_cool.to_numpy()[1:], offline.ud_cool.to_numpy()[:-1])


def test_nn_mpc_over_opc_ua_equals_the_offline_loop_but_for_wall_times(served, pki):
    live, stats = run(live_run("nn-mpc", served, pki), 240)
    offline = offline_run("nn-mpc")
    for log in (live, offline):  # the condition of the tolerance: no solve near a time limit
        assert log.solve_time.max() < 1.25
    check_equal(live, offline, WALL_TIMES)
    assert live.solve_time.notna().sum() == offline.solve_time.notna().sum() == 100  # every 6 s
    assert stats["trips"] == 0

"""The TCLab path (tcu_lib.live.tclab_unit): the study's runtime, controllers and monitor on tclab's emulator.

``tclab.TCLabModel`` is a plant this project did not write (two heaters, two thermistors, ambient 21 degC).
What is checked, each bounded in time:

* lockstep, the PI: the live run is a plain loop of ``TCLabModel`` and the study's PI, bit for bit (the
  runtime adds nothing to the loop but its logging);
* a PRBS collected through the live path (the command line, lockstep) identifies the emulator: the linear
  model of eq. (4) with the heat-loss term, by maximum likelihood (:func:`tcu_lib.models.linear.fit_mle`),
  finds the emulator's ambient (21 degC), its steady gain (from its equations, 59.9 K at full heater) and
  its slow pole (the sensor's 140 s);
* at the emulator's speedup (60 lab seconds per wall second, free-running): the PI (through the command line)
  and the linear MPC of that model track steps, the heater stays in 0..100 %, the log passes the study's
  schema and the kit is left with its heaters off.

Why the linear MPC and not the NN-MPC: the committed models are the simulated TCU's (another plant), and
training an NNARX on the kit's data takes minutes (notebook 03), too long for ``make test``; the linear fit
takes a fraction of a second. The NN-MPC on the kit is ``byo`` on the PRBS log, then ``run --controller
nn-mpc --models ROOT/models`` (docs/live.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
import random
import signal
import warnings

import numpy as np
import pytest
import tclab

from tcu_lib.data import resample
from tcu_lib.data.logs import load_log
from tcu_lib.live.__main__ import main
from tcu_lib.live.controllers import PRBS, build
from tcu_lib.live.runtime import LiveRun, RunSettings
from tcu_lib.live.tclab_unit import TCLAB_MONITOR_LIMITS, TCLabSettings, TCLabUnit
from tcu_lib.live.unit import Command, LinkLost, Refused
from tcu_lib.loop.pi import PIController
from tcu_lib.loop.references import Steps
from tcu_lib.models.linear import fit_mle

pytestmark = pytest.mark.slow  # servers, clients and clusters on 127.0.0.1

KP, KI = 0.08, 0.0006  # PI gains for the kit (1/K, 1/(K s)): tuned on the emulator, docs/live.md
SPEEDUP = 60.0
#: The emulator's steady rise of heater 1 above ambient at Q1 = 100 %, from its equations (tclab.py,
#: TCLabModel.update): 0 = P1 Q1 / 5720 - d1 / 20 - (d1 - d2) / 100 and 0 = -d2 / 20 + (d1 - d2) / 100.
GAIN_K = (200.0 * 100.0 / 5720.0) / (1 / 20 + (1 - 1 / 6) / 100)


@pytest.fixture(autouse=True)
def real_time_lab_clock():
    """tclab's lab clock is global: every test leaves it at real time."""
    yield
    tclab.labtime.set_rate(1.0)


def run(coro, timeout_s: float):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


@contextlib.contextmanager
def bounded(seconds: int):
    """A command line run in this process, stopped with TimeoutError after ``seconds`` of wall time."""
    def expire(signum, frame):
        raise TimeoutError(f"the command ran over its {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def emulator(**kw) -> TCLabUnit:
    return TCLabUnit(TCLabSettings(emulator=True, **kw))


def test_a_lockstep_run_is_the_plain_loop_of_the_emulator_and_the_pi():
    profile = Steps((0.0, 200.0), (35.0, 40.0), 400.0)
    unit = emulator(lockstep=True, seed=5)
    live = LiveRun(unit, PIController(Kp=KP, Ki=KI, cooler=False), profile,
                   RunSettings(lockstep=True, progress_s=None), out=io.StringIO())
    log = run(live.run(), 60)

    random.seed(5)  # the plain loop: read T1, the PI, write Q1, one second of the emulator
    lab, pi = tclab.TCLabModel(synced=False), PIController(Kp=KP, Ki=KI, cooler=False)
    y, u = [], []
    for k in range(400):
        y.append(lab.T1)
        u.append(pi.step(np.array([y[-1]]), profile(float(k)))[0])
        lab.Q1(100.0 * u[-1])
        lab.update(t=float(k + 1))
    np.testing.assert_array_equal(log.T_feed.to_numpy(), y)
    np.testing.assert_array_equal(log.u_heat.to_numpy(), u)
    # Q1 read back a second later (in percent and back: the same rounding)
    np.testing.assert_array_equal(log.out_heat.to_numpy()[1:], [100.0 * v / 100.0 for v in u[:-1]])
    assert (log.u_cool == 0).all() and live.stats["trips"] == 0 and log.u_heat.max() == 1.0
    assert unit._model.Q1() == 0.0 and not unit.connected  # left safe


@pytest.fixture(scope="module")
def prbs_log(tmp_path_factory):
    """A PRBS of 40 minutes collected through the live path: the command line, lockstep emulator."""
    path = tmp_path_factory.mktemp("tclab") / "prbs.csv"
    with bounded(60):
        code = main(["run", "--tclab-emulator", "--lockstep", "--controller", "prbs", "--prbs-high", "0.8",
                     "--prbs-hold", "60", "--prbs-seed", "2", "--tclab-seed", "1", "--duration", "2400",
                     "--log", str(path), "--quiet"])
    assert code == 0
    return path


@pytest.fixture(scope="module")
def identified(prbs_log):
    log = load_log(prbs_log, period_s=1.0)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "fit_mle: u_cool not excited")  # the kit has no cooler
        return fit_mle([resample(log, period_s=6.0, log_period_s=1.0)], loss=True)


def test_a_prbs_through_the_live_path_identifies_the_emulator(prbs_log, identified):
    log = load_log(prbs_log, period_s=1.0)  # the study's schema
    assert len(log) == 2400 and "r" not in log.columns  # an open-loop experiment: no reference
    assert set(log.u_heat.unique()) == {0.0, 0.8} and (log.u_cool == 0).all()
    m = identified
    assert m.b_c == 0.0 and m.fit_info["fixed_parameters"] == {"b_c": 0.0}
    assert abs(m.T_loss - 21.0) < 0.5  # the emulator's ambient Ta
    assert abs(m.b_h / m.ell - GAIN_K) < 0.05 * GAIN_K  # steady gain at full heater [K]
    assert abs(m.ell - (1 - math.exp(-6.0 / 140.0))) < 0.1 * m.ell  # the sensor's lag, 140 s


def tracked(log, profile, within_K: float):
    """Mean |T1 - r| over the last 30 s of every hold below ``within_K``; the errors."""
    ends = [*profile.times[1:], profile.duration]
    errors = [float((log.T_feed - log.r)[(log.t >= end - 30) & (log.t < end)].abs().mean()) for end in ends]
    assert max(errors) < within_K, errors
    return errors


def check_log(log, unit):
    assert (log.u_heat.between(0.0, 1.0)).all() and (log.out_heat.between(0.0, 1.0)).all()  # 0..100 %
    # free-running at 60x on shared cores a late tick can trip (and restart cold): rare, not the rule
    assert (log.u_cool == 0).all() and (log.live_safe == 1).mean() <= 0.03
    assert unit._model.Q1() == 0.0 and unit._model.Q2() == 0.0  # the kit left with its heaters off


def test_the_linear_mpc_identified_on_the_kit_tracks_steps_at_speedup(identified, tmp_path):
    models = tmp_path / "models"
    identified.save(models / "linear.json")
    identified.save(models / "linear_deployed.json")  # deployed = the ML fit here (no ALS on one log)
    controller, monitor = build("linear-mle", models, KP, KI, cooler=False, limits=TCLAB_MONITOR_LIMITS)
    profile = Steps((0.0, 200.0, 400.0), (40.0, 46.0, 42.0), 600.0)
    unit = emulator(speedup=SPEEDUP, seed=3)
    live = LiveRun(unit, controller, profile, RunSettings(speed=SPEEDUP, progress_s=None), monitor=monitor,
                   out=io.StringIO())
    run(live.run(), 600 / SPEEDUP + 30)
    log = load_log(live.save(tmp_path / "mpc.csv"), period_s=None)
    check_log(log, unit)
    tracked(log, profile, 1.5)
    assert log.solve_time.notna().sum() >= 90  # the MPC ran (every 6 s)


def test_the_pi_at_speedup_through_the_command_line(tmp_path):
    profile = tmp_path / "profile.csv"
    profile.write_text("t,r\n0,40\n150,44\n300,44\n")
    log_path = tmp_path / "pi.csv"
    with bounded(60):
        assert main(["run", "--tclab-emulator", "--speedup", str(SPEEDUP), "--controller", "pi", "--kp",
                     str(KP), "--ki", str(KI), "--reference", str(profile), "--log", str(log_path),
                     "--quiet"]) == 0
    log = load_log(log_path, period_s=None)
    # free-running at 60x (17 ms a tick) on shared cores: a tick more than a tick late is skipped, not logged
    assert 240 <= len(log) <= 300 and log.t.max() >= 295
    assert (log.u_heat.between(0.0, 1.0)).all() and (log.u_cool == 0).all()
    err = (log.T_feed - log.r)[log.t >= 270].abs().mean()
    assert err < 1.5, err


# ---------------------------------------------------------------------------------------- the unit itself
def test_the_kit_refuses_to_cool_and_a_duty_out_of_range():
    async def go():
        unit = emulator(lockstep=True)
        await unit.connect()
        try:
            with pytest.raises(Refused, match="the kit has no cooler; got a valve command 1.0"):
                await unit.write(Command(0.5, 1.0, 1, 1))
            with pytest.raises(Refused, match=r"heater duty must lie in \[0, 1\], got 1.5"):
                await unit.write(Command(1.5, 0.0, 1, 1))
            with pytest.raises(Refused, match="expected the next step 1, got 3"):
                await unit.write(Command(0.5, 0.0, 1, 3))
            return unit.k, unit.lab.Q1()
        finally:
            await unit.close()

    assert run(go(), 10) == (0, 0.0)  # nothing applied, no step taken


def test_the_interlock_holds_the_heater_off_above_the_limit():
    async def go():
        unit = emulator(lockstep=True, max_temperature=30.0, hysteresis_K=2.0)
        await unit.connect()
        seen = []
        for k in range(1, 900):
            reading = await unit.read()
            await unit.write(Command(1.0, 0.0, k, k))  # full heat, whatever the temperature
            seen.append((reading.values["feed"].value, reading.values["interlock"].value, unit.lab.Q1()))
        await unit.close()
        return np.array(seen)

    seen = run(go(), 30)
    T1, lock, q1 = seen.T
    assert lock.any() and (~lock.astype(bool)).any()
    assert (q1[lock == 1] == 0).all() and (q1[lock == 0] == 100).all()
    assert T1.max() < 34.0  # cut at 30 degC; the heater, 140 s ahead of the sensor, still warms it a little
    on = np.flatnonzero(np.diff(lock) == 1) + 1
    off = np.flatnonzero(np.diff(lock) == -1) + 1
    assert (T1[on] >= 30.0).all() and (T1[off] < 28.0).all()


def test_no_kit_is_a_lost_link_with_the_reason():
    async def go():
        await TCLabUnit(TCLabSettings(port="/dev/no-such-tclab")).connect()

    with pytest.raises(LinkLost,
                       match="connect to TCLab kit on /dev/no-such-tclab: RuntimeError: No Arduino"):
        run(go(), 10)
    with pytest.raises(LinkLost, match="not connected"):
        run(emulator().read(), 10)


@pytest.mark.parametrize("kw, match", [
    ({"speedup": 5.0}, "a kit runs in real time; speedup 5.0"),
    ({"lockstep": True}, "need the emulator"),
    ({"emulator": True, "speedup": 0.0}, "speedup: expected a number > 0"),
    ({"emulator": True, "seed": -1}, "seed: expected an integer >= 0"),
    ({"max_temperature": math.nan}, "max_temperature: expected a finite number"),
    ({"hysteresis_K": -1.0}, "hysteresis_K: expected a number >= 0")])
def test_tclab_settings_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        TCLabSettings(**kw)


def test_the_prbs_repeats_after_a_reset_and_checks_its_levels():
    p = PRBS(0.1, 0.7, hold_s=3, seed=4)
    first = [p.step(None, math.nan) for _ in range(60)]
    p.reset()
    assert [p.step(None, math.nan) for _ in range(60)] == first
    levels = np.array([u for u, _ in first])
    assert set(levels) == {0.1, 0.7} and all(c == 0.0 for _, c in first)
    assert (np.flatnonzero(np.diff(levels)) % 3 == 2).all()  # switches only at multiples of hold_s
    with pytest.raises(ValueError, match="expected 0 <= low < high <= 1, got low 0.5, high 0.5"):
        PRBS(0.5, 0.5)
    with pytest.raises(ValueError, match="hold_s: expected an integer >= 1"):
        PRBS(hold_s=0)


def test_command_line_errors_of_the_tclab_path(capsys, tmp_path):
    profile = tmp_path / "p.csv"
    profile.write_text("t,r\n0,40\n10,40\n")
    assert main(["run", "--tclab", "--speedup", "5", "--kp", "1", "--ki", "0", "--reference",
                 str(profile)]) == 2
    assert "a kit runs in real time" in capsys.readouterr().err
    assert main(["run", "--tclab-emulator", "--controller", "linear-mpc", "--reference", str(profile)]) == 2
    assert "controller 'linear-mpc': needs a model folder" in capsys.readouterr().err
    for args, said in ((["--reference", "unit", "--kp", "1", "--ki", "0"], "the kit has no setpoint"),
                       (["--controller", "prbs"], "give --duration SECONDS"),
                       (["--reference", str(profile)], "give --kp and --ki")):
        with pytest.raises(SystemExit):
            main(["run", "--tclab-emulator", *args])
        assert said in capsys.readouterr().err

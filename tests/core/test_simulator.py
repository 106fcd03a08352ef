"""The real-time Simulator: zero-order hold, directions, health events, safe state."""
import math

import numpy as np
import pytest

from sim_core import runs
from sim_core.scene import load_scene
from sim_core.simulator import Simulator
from sim_core.waveforms import PRESETS, constant_pair, reduced_duty_pair, sine_pair


def test_advance_matches_offline_run():
    scene = load_scene("leg_energy_recovery")
    sim = Simulator(scene, "rk4")
    ys = []
    for k in range(2000):
        ys.append(sim.advance(scene.drive.value(sim.t_s), 1e-3).stroke_m)
    run = runs.simulate(scene, "rk4", 1e-3, duration_s=2.0)
    assert np.allclose(ys, run["stroke_m"][1:], rtol=0, atol=1e-12)


def test_top_moves_up_bottom_moves_down():
    scene = load_scene("bare")
    for u, sign in (((3000.0, 0.0), 1), ((0.0, 3000.0), -1)):
        sim = Simulator(scene)
        d0 = sim.outputs().stroke_m
        for _ in range(500):
            out = sim.advance(u, 1e-3)
        assert sign * (out.stroke_m - d0) > 5e-4
        assert out.knee_angle_rad is None


def test_leg_outputs_present():
    sim = Simulator(load_scene("leg_squat"))
    out = sim.advance((3000.0, 0.0), 1e-3)
    assert out.knee_angle_rad is not None and math.isfinite(out.knee_torque_nm)


def test_breakdown_event_at_6kv():
    sim = Simulator(load_scene("bare"))
    events = []
    for _ in range(300):
        events += sim.advance((6000.0, 0.0), 1e-3).events
    assert "dielectric_breakdown" in [e.name for e in events]
    assert [e.name for e in sim.events].count("dielectric_breakdown") == 1  # rising edge only


def test_instability_is_named_and_safe_state_keeps_outputs_finite():
    scene = load_scene("mass_dashpot", {"load.damping_n_s_per_m": 100.0})
    sim = Simulator(scene, "euler")
    for k in range(200):
        out = sim.advance(scene.drive.value(sim.t_s), 5e-3)
        assert all(math.isfinite(v) for v in (out.stroke_m, out.velocity_m_per_s, *out.current_a))
    names = [e.name for e in sim.events]
    assert "unstable" in names or "non_finite" in names
    assert sim.safe_state


def test_bad_arguments():
    sim = Simulator(load_scene("bare"))
    with pytest.raises(ValueError, match="not finite"):
        sim.advance((float("nan"), 0.0), 1e-3)
    with pytest.raises(ValueError, match="dt_s"):
        sim.advance((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="solver"):
        Simulator(load_scene("bare"), "rk45")


def test_square_wave_duty_phase_and_edges():
    w = PRESETS["leg_energy_recovery"]
    assert w.value(0.5) == (3000.0, 0.0)
    assert w.value(1.1) == (0.0, 0.0)
    assert w.value(1.5) == (0.0, 3000.0)
    assert w.value(1.0) == (0.0, 0.0) and w.value(1.2) == (0.0, 3000.0)  # an edge counts as after it
    assert w.edges(0.0, 2.0) == [1.0, 1.2]
    g = reduced_duty_pair(1000.0, 1.0, 0.2)
    assert g.value(0.1) == (1000.0, 0.0) and g.value(0.3) == (0.0, 0.0) and g.value(0.6) == (0.0, 1000.0)


def test_sine_pairs():
    h = sine_pair(3000.0, 1.0)
    assert h.value(0.25) == pytest.approx((3000.0, 0.0))
    assert h.value(0.75) == pytest.approx((0.0, 3000.0))
    o = sine_pair(3000.0, 1.0, "offset")
    assert o.value(0.0) == pytest.approx((1500.0, 1500.0))
    assert constant_pair(10.0, 20.0).value(3.0) == (10.0, 20.0)


def _trip(sim):
    """Drive sim (rk4 at 1 ms on mass_dashpot c = 30 N s/m: beyond RK4's limit) into its safe state."""
    for _ in range(500):
        sim.step((3000.0, 0.0), 1e-3)
        if sim.safe_state:
            return
    raise AssertionError("no safe state")


def test_safe_state_names_the_fallback_and_reset_restores_the_configured_solver():
    """Issue 9 item 2: in the safe state solver/n_substeps/jac_every name the fallback in use
    (ros2, >= 10 sub-steps, J every step) and events say so; reset() restores what was configured,
    and the restored simulator steps exactly like a fresh one."""
    scene = load_scene("mass_dashpot", overrides={"load.damping_n_s_per_m": 30.0})
    sim = Simulator(scene, "rk4", n_substeps=1, jac_every=7)
    h_cfg = 1e-3
    _trip(sim)
    assert (sim.solver, sim.n_substeps, sim.jac_every) == ("ros2", 10, 1)
    assert (sim.configured_solver, sim.configured_n_substeps, sim.configured_jac_every) == ("rk4", 1, 7)
    fatal = [e for e in sim.events if e.fatal]
    assert fatal and "solver rk4" in fatal[0].detail and f"step {h_cfg:g} s" in fatal[0].detail
    for _ in range(400):  # a later event in the safe state names the solver in use
        new = sim.step((6000.0, 0.0), 1e-3)
        if new:
            assert all("solver ros2 (safe-state fallback)" in e.detail and "/10 sub-steps" in e.detail for e in new)
    sim.reset()
    assert not sim.safe_state and sim.events == [] and sim.t_s == 0.0
    assert (sim.solver, sim.n_substeps, sim.jac_every) == ("rk4", 1, 7)
    fresh = Simulator(scene, "rk4", n_substeps=1, jac_every=7)
    for k in range(50):
        u = (2000.0 * (k % 2), 0.0)
        sim.step(u, 1e-3)
        fresh.step(u, 1e-3)
        assert np.array_equal(sim.x, fresh.x)
    # and a Rosenbrock configuration comes back with its Jacobian rule too
    sim2 = Simulator(scene, "lie", n_substeps=2, jac_every=5)
    sim2._enter_safe_state()
    assert (sim2.solver, sim2.n_substeps, sim2.jac_every) == ("ros2", 10, 1)
    sim2.reset()
    assert (sim2.solver, sim2.n_substeps, sim2.jac_every) == ("lie", 2, 5)


def test_output_vector_into_a_row_equals_a_new_vector_and_refuses_other_layouts():
    """``output_vector(out)`` calls the compiled overload without numba's type check: a row of a
    C-contiguous buffer gets the same numbers as a new vector; any other layout is refused."""
    sim = Simulator(load_scene("bare"))
    sim.step((3000.0, 0.0), 1e-3, 5)
    fresh = sim.output_vector()
    buf = np.full((3, fresh.size), np.nan)
    sim.output_vector(buf[1])
    assert np.array_equal(buf[1], fresh) and np.isnan(buf[0]).all() and np.isnan(buf[2]).all()
    for bad in (np.empty((fresh.size, 2))[:, 0], np.empty(fresh.size, dtype=np.float32), np.empty(fresh.size + 1)):
        with pytest.raises(ValueError, match="out:"):
            sim.output_vector(bad)


@pytest.mark.parametrize("scene_name,solver,h,overrides", [
    ("leg_energy_recovery", "ros2", 1e-3, {}),
    ("bare", "rk4", 1e-3, {}),
    ("mass_dashpot", "euler", 5e-3, {"load.damping_n_s_per_m": 100.0}),  # goes unstable: the safe state
])
def test_a_step_writing_its_row_equals_a_step_then_output_vector(scene_name, solver, h, overrides):
    """``step(..., row=i)`` writes the outputs in the step's own compiled call: bit-identical to a
    separate ``output_vector`` after the step, for every step of a drive, including the step that
    enters the safe state (whose outputs are those of the rest state it returns to)."""
    scene = load_scene(scene_name, overrides)
    a, b = Simulator(scene, solver), Simulator(scene, solver)
    rows = np.full((200, a.output_vector().size), np.nan)
    a.bind_rows(rows)
    for k in range(200):
        u = scene.drive.value(k * h)
        ev_a, ev_b = a.step(u, h, 1 + k % 3, row=k), b.step(u, h, 1 + k % 3)
        assert [e.name for e in ev_a] == [e.name for e in ev_b]
        np.testing.assert_array_equal(rows[k], b.output_vector())
        assert a.row_finite == bool(np.isfinite(rows[k]).all())
    assert a.safe_state == b.safe_state and (scene_name != "mass_dashpot" or a.safe_state)
    a.step((0.0, 0.0), h, 1, row=-1)
    assert not a.row_finite  # no row written
    a.step((0.0, 0.0), h, 1, row=len(rows))  # out of range: no row written, nothing raised
    assert not a.row_finite
    assert not np.isnan(rows).any()


def test_bind_rows_refuses_a_buffer_the_compiled_step_cannot_take():
    sim = Simulator(load_scene("bare"))
    n = sim.output_vector().size
    ro = np.zeros((3, n))
    ro.flags.writeable = False
    for bad in (np.zeros((3, n + 1)), np.zeros((3, n), dtype=np.float32), np.zeros((n, 3)).T, np.zeros(n), ro,
                [[0.0] * n]):
        with pytest.raises(ValueError, match="rows:"):
            sim.bind_rows(bad)
    sim.bind_rows(np.zeros((2, n)))
    sim.reset()  # the binding outlives a reset
    sim.step((3000.0, 0.0), 1e-3, 1, row=1)
    assert sim.rows.shape == (2, n) and np.array_equal(sim.rows[1], sim.output_vector())


@pytest.mark.parametrize("wave", [PRESETS["leg_energy_recovery"], reduced_duty_pair(2500.0, 1.3, 0.3),
                                  sine_pair(3000.0, 2.0), sine_pair(3000.0, 2.0, "offset"),
                                  constant_pair(1200.0, 300.0)])
def test_a_waveform_value_is_the_compiled_wave_value_exactly(wave):
    """``value`` calls the compiled ``wave_value`` through its bound overload (resolved once per
    waveform): the same numbers as the dispatcher's call on a fresh buffer, as Python floats."""
    from sim_core.waveforms import wave_value

    rng = np.random.default_rng(7)
    wp = wave.packed
    for t in [0.0, *rng.uniform(0.0, 10.0, 500), *(k / (4 * wave.frequency_hz) for k in range(40))]:
        got = wave.value(t)
        ref = np.empty(2)
        wave_value(wp, float(t), ref)
        assert got == (ref[0], ref[1]) and all(type(v) is float for v in got)


_COLD_STEP = """
import numpy as np
from sim_core.scene import load_scene
from sim_core.simulator import Simulator
sim = Simulator(load_scene("leg_energy_recovery"))
sim.step((1000.0, 0.0), 1e-3)  # the step kernel compiled first: before any outputs function
rows = np.zeros((1, sim.output_vector().size))
sim.bind_rows(rows)
sim.step((1000.0, 0.0), 1e-3, 1, 0)
assert np.array_equal(rows[0], sim.output_vector())
print("ok")
"""


def test_the_step_kernel_compiles_on_an_empty_cache_before_anything_else(tmp_path):
    """``kernels.advance`` is compiled without the reference-counting runtime and its callees
    inherit that: one that allocates fails to compile, but only when the kernel is the first to
    compile it (a warm cache, or a callee compiled earlier by another path, hides it). So: a
    fresh process, an empty numba cache, the step first."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, DCDEA_NUMBA_CACHE=str(tmp_path / "numba"),
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("NUMBA_CACHE_DIR", None)  # it would take precedence over DCDEA_NUMBA_CACHE
    done = subprocess.run([sys.executable, "-c", _COLD_STEP], capture_output=True, text=True, env=env,
                          timeout=600, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]

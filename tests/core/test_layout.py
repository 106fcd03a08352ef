"""The variant points: one source for the codes the compiled code reads, named indices, the load registry."""
import dataclasses

import numpy as np
import pytest

from sim_core import layout, loads, model
from sim_core import params as pm
from sim_core.scene import list_scenes, load_scene


@pytest.mark.parametrize("prefix,names,module", [
    ("P_", layout.P_NAMES, model), ("F_", layout.F_NAMES, model), ("O_", model.OUT_NAMES, model),
    ("MB_", model.MEMBRANE_FIELDS, model),
])
def test_named_indices_match_their_name_lists(prefix, names, module):
    """The explicit constants (model.P_RS, model.O_STROKE_M, ...) are the positions of their names."""
    for k, name in enumerate(names):
        assert getattr(module, prefix + name.upper()) == k, name
    constants = [n for n, v in vars(module).items() if n.startswith(prefix) and isinstance(v, int)]
    assert len(constants) == len(names), sorted(set(constants) - {prefix + n.upper() for n in names})


def test_membrane_is_a_named_tuple_in_field_order():
    scene = load_scene("bare")
    m = model.membrane(0, scene.x0, np.array([3000.0, 0.0]), scene.P, scene.F, 0.0)
    assert m._fields == model.MEMBRANE_FIELDS
    assert m.H == m[model.MB_H] and m.lam1 == m[model.MB_LAM1] and m.E == pytest.approx(m.phi / m.H)


def test_fidelity_choices_are_the_enumerations():
    fields = {f.name: f.metadata["choices"] for f in dataclasses.fields(pm.Fidelity)}
    assert fields["electrical"] == layout.choices(layout.ElectricalKind)
    assert fields["material"] == layout.choices(layout.MaterialKind)
    assert fields["capacitance"] == layout.choices(layout.CapacitanceKind)
    assert fields["inertia"] == layout.choices(layout.InertiaKind)
    assert fields["force_model"] == layout.choices(layout.ForceModel)
    load_kind = {f.name: f.metadata["choices"] for f in dataclasses.fields(pm.Load)}["kind"]
    assert load_kind == loads.NAMES == tuple(m.NAME for m in loads.LOADS)


@pytest.mark.parametrize("name", list_scenes())
def test_packed_codes_follow_the_names(name):
    scene = load_scene(name)
    fid, F = scene.params.fidelity, scene.F
    assert F[model.F_ELECTRICAL] == layout.ElectricalKind[fid.electrical.upper()]
    assert F[model.F_MATERIAL] == layout.MaterialKind[fid.material.upper()]
    assert F[model.F_CAPACITANCE] == layout.CapacitanceKind[fid.capacitance.upper()]
    assert F[model.F_INERTIA] == layout.InertiaKind[fid.inertia.upper()]
    assert loads.LOADS[F[model.F_LOAD]].NAME == scene.params.load.kind


def test_every_load_is_dispatched_to_its_own_module():
    """A load in the registry without its branch in loads.terms / loads.observe would fall through to
    the bare rod: each load's terms, seen through the dispatcher, are its module's plus the rod's."""
    P = load_scene("leg_squat").P.copy()
    P[model.P_M] = 0.013
    d, v, fm, g, m_rod, f_rod, pot = 1.3e-3, 0.07, 0.21, 9.81, 0.002, -0.002 * 9.81, 1e-4
    assert loads.LOADS[0].NAME == "none"
    bare = loads.terms(0, d, v, P, g, m_rod, f_rod)
    assert tuple(bare) == (m_rod, f_rod, 0.0, 0.0, 0.0)
    assert tuple(loads.observe(0, d, v, fm, P, pot)) == (pot, 0.0, 0.0, 0.0)
    for kind, mod in enumerate(loads.LOADS[1:], start=1):
        own = mod.terms(d, v, P, g)
        seen = loads.terms(kind, d, v, P, g, m_rod, f_rod)
        assert seen.mass_kg == pytest.approx(m_rod + own.mass_kg, rel=1e-15) and own.mass_kg > 0, mod.NAME
        assert seen.force_n == pytest.approx(f_rod + own.force_n, rel=1e-15), mod.NAME
        assert tuple(seen)[2:] == pytest.approx(tuple(own)[2:], rel=1e-15), mod.NAME
        assert tuple(loads.observe(kind, d, v, fm, P, pot)) == pytest.approx(tuple(mod.observe(d, v, fm, P, pot)))
        assert loads.by_name(mod.NAME) is mod
        assert isinstance(mod.GRAVITY_ALWAYS, bool) and mod.DESCRIPTION


def test_a_load_module_holds_its_python_side_rules():
    """Gravity and damping come from the load's module (the leg forces gravity, its knee damps)."""
    leg = load_scene("leg_squat")
    assert leg.F[model.F_GRAVITY] == 1
    off = load_scene("leg_squat", {"load.gravity_on": False})
    assert off.F[model.F_GRAVITY] == 1  # the leg stands on the ground whatever gravity_on says
    quiet = {"fidelity.inertia": "quasi_static", "fidelity.material": "elastic", "fidelity.electrical": "ideal"}
    assert not load_scene("mass_dashpot", quiet).algebraic  # its dashpot damps the balance
    assert load_scene("mass_dashpot", {**quiet, "load.damping_n_s_per_m": 0.0}).algebraic
    assert load_scene("payload", quiet).algebraic

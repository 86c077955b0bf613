"""Beds: the pour and the deposition, real packings at rest, their statistics, and the cache."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slswf import bed as bed_mod
from slswf.engines.lammps import far_sleepers
from slswf.engines.lammps.pour import SETTLE_DAMPING, build

from .conftest import make_scene, small_bed_fields


@pytest.fixture(scope="module")
def poured():
    s = make_scene(bed=small_bed_fields(thickness=0.25e-3, packing="poured"), laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]})
    return s, build(s)


def test_poured_bed_is_a_packing_at_rest(poured):
    s, b = poured
    st = b.info["stats"]
    assert b.info["settled"], "the pour ended by its time limit, not at rest"
    assert 30 <= b.n <= 400
    assert 0.40 < st["packing_fraction"] < 0.66
    assert st["mean_coordination"] > 3.0
    pairs, delta = b.contacts()
    assert delta.max() < 0.02 * s.bed.particle_radius  # tiny overlaps: a settled, not squeezed, bed
    r = b.radius
    assert np.all(b.xyz[:, 0] - r > -0.02 * r.min()) and np.all(b.xyz[:, 0] + r < s.bed.length + 0.02 * r.min())
    assert np.all(b.xyz[:, 2] - r > -0.02 * r.min())  # nothing sank through the plate
    assert st["height_m"] < 2.5 * s.bed.thickness


def test_bed_is_cached_by_parameters_and_seed(poured):
    s, b = poured
    again = build(s)
    assert again.folder == b.folder and again.info == b.info  # read from the cache, not made again
    np.testing.assert_array_equal(again.xyz, b.xyz)
    path = {"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]}
    other = make_scene(bed=small_bed_fields(thickness=0.25e-3, packing="poured"), seed=2, laser=path)
    assert bed_mod.bed_key(other) != bed_mod.bed_key(s)
    deposited = make_scene(bed=small_bed_fields(thickness=0.25e-3), laser=path)  # the default packing
    assert deposited.bed.packing == "deposited" and bed_mod.bed_key(deposited) != bed_mod.bed_key(s)
    # laser and effect settings do not change the bed: a power sweep shares one bed
    hot = make_scene(bed=small_bed_fields(thickness=0.25e-3, packing="poured"), laser={"power": 2.0, **path})
    assert bed_mod.bed_key(hot) == bed_mod.bed_key(s)


def test_polydisperse_bed_keeps_its_radius_distribution():
    s = make_scene(bed=small_bed_fields(radius_distribution="uniform", radius_min=25e-6, radius_max=50e-6, particle_radius=37.5e-6),
                   laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]})
    b = build(s)
    assert b.radius.min() >= 25e-6 and b.radius.max() <= 50e-6
    assert b.radius.std() > 3e-6
    assert b.info["settled"]


def test_bed_deck_is_separate_and_readable(poured):
    _, b = poured
    deck = (b.folder / "in.bed.lammps").read_text()
    assert "fix             gravity" in deck and "nve/sphere" in deck
    assert "heat" not in deck  # no thermal physics in the pour
    assert (b.folder / "bed.data").read_text().startswith("slswf bed")


def _spin_down(tmp_path, deck: str) -> tuple[float, float]:
    """|omega_z| of two spheres set spinning about the vertical (one on the plate, one resting on
    a sphere held still below it) after 480 contact times under the pour's contacts, over their
    initial spin: nothing but twisting friction resists spin about a contact normal."""
    from slswf.engines.lammps.mpi import new_lammps, working_directory

    r, rho = 50e-6, 1000.0
    xyz = np.array([[0.2e-3, 0.3e-3, r], [0.45e-3, 0.3e-3, r], [0.45e-3, 0.3e-3, 3 * r]])
    bed_mod.write_data(tmp_path / "init.data", xyz, np.full(3, r), rho, (0.6e-3, 0.6e-3, 0.4e-3))
    with working_directory(tmp_path):
        lmp = new_lammps(log="log.spin")
        try:
            lmp.commands_string(deck)
            lmp.command("group spin id 1 3")
            lmp.command("group base id 2")
            lmp.command("fix hold base setforce 0.0 0.0 0.0")
            lmp.command("velocity spin set 0.0 0.0 0.0")
            lmp.command("set group spin omega 0.0 0.0 200.0")
            lmp.command("run 12000")
            om = lmp.numpy.extract_atom("omega")[: lmp.extract_setting("nlocal")]
            tag = lmp.numpy.extract_atom("id")[: lmp.extract_setting("nlocal")]
            z = {int(i): abs(float(o[2])) / 200.0 for i, o in zip(tag, om)}
        finally:
            lmp.close()
    return z[1], z[3]


def test_pour_contacts_stop_a_sphere_spinning_on_its_contact(tmp_path):
    """The pour settles until every sphere is at rest; spin about a contact normal is resisted by
    twisting friction only (pair and walls), without which a few spheres spun (and, on a tilted
    contact, rolled round in circles) for ~0.1 s of the Table 1 pour and held its end."""
    from slswf.engines.lammps.pour import pour_deck, pour_parameters

    s = make_scene(bed=small_bed_fields(), laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]})
    params = pour_parameters(s, np.full(10, 50e-6))
    deck = pour_deck(s, params)
    contact_lines = [ln for ln in deck.splitlines() if ln.startswith(("pair_coeff", "fix")) and "hooke" in ln]
    assert len(contact_lines) == 4 and all("twisting marshall" in ln for ln in contact_lines)
    assert 12000 * params["timestep"] > 400 * params["contact_time"]
    on_plate, on_sphere = _spin_down(tmp_path, deck)
    # measured: 0.08 and 0.55 (Marshall's twisting torque is small: mu_t times the contact radius)
    assert on_plate < 0.2 and on_sphere < 0.8
    free_plate, free_sphere = _spin_down(tmp_path, deck.replace(" twisting marshall", ""))
    assert free_plate > 0.99 and free_sphere > 0.99  # without it the spin stays


# --- deposited beds (bed.packing = "deposited") ----------------------------------------------------

def unheld(xyz: np.ndarray, r: np.ndarray, length: float, width: float) -> list[int]:
    """Spheres not held where the deposition left them: off the plate and with gravity outside the
    cone of the contact normals of what was there before them (spheres placed earlier, which have
    lower indices, and side walls), by a non-negative least-squares fit of the weight."""
    from scipy.optimize import nnls
    from scipy.spatial import cKDTree

    tol = 1e-6 * r.min()
    pairs = cKDTree(xyz).query_pairs(2 * r.max() * (1 + 1e-6), output_type="ndarray")
    gap = np.linalg.norm(xyz[pairs[:, 0]] - xyz[pairs[:, 1]], axis=1) - r[pairs[:, 0]] - r[pairs[:, 1]]
    earlier: dict[int, list[int]] = {}
    for a, b in pairs[np.abs(gap) <= tol]:
        earlier.setdefault(int(max(a, b)), []).append(int(min(a, b)))
    out = []
    for i, (p, ri) in enumerate(zip(xyz, r)):
        if p[2] - ri <= tol:
            continue
        normals = [(p - xyz[j]) / np.linalg.norm(p - xyz[j]) for j in earlier.get(i, [])]
        normals += [np.array(n, float) for on, n in ((p[0] - ri <= tol, (1, 0, 0)), (length - ri - p[0] <= tol, (-1, 0, 0)),
                                                      (p[1] - ri <= tol, (0, 1, 0)), (width - ri - p[1] <= tol, (0, -1, 0))) if on]
        if not normals or nnls(np.array(normals).T, np.array([0.0, 0.0, 1.0]))[1] > 1e-6:
            out.append(i)
    return out


def _supports(xyz: np.ndarray, r: np.ndarray, i: int, tol: float) -> int:
    d = np.linalg.norm(xyz - xyz[i], axis=1) - (r + r[i])
    return int(np.sum((np.abs(d) <= tol) & (np.arange(len(r)) != i) & (xyz[:, 2] < xyz[i, 2])))


@pytest.mark.parametrize("poly", [False, True])
def test_deposition_touches_without_overlap_and_leaves_every_sphere_held(poly):
    from slswf.core.deposition import deposit

    rng = np.random.default_rng(7)
    n, L, W = 300, 0.8e-3, 0.5e-3
    r = rng.uniform(30e-6, 60e-6, n) if poly else np.full(n, 50e-6)
    xyz = deposit(r, L, W, rng)
    i, j = np.triu_indices(n, 1)
    gap = np.linalg.norm(xyz[i] - xyz[j], axis=1) - r[i] - r[j]
    assert gap.min() > -1e-9 * r.min()  # touching, never overlapping
    assert np.all(xyz[:, 0] >= r * (1 - 1e-12)) and np.all(xyz[:, 0] <= L - r * (1 - 1e-12))
    assert np.all(xyz[:, 1] >= r * (1 - 1e-12)) and np.all(xyz[:, 1] <= W - r * (1 - 1e-12))
    assert np.all(xyz[:, 2] >= r * (1 - 1e-12))
    tol = 1e-9 * r.min()
    on_plate = xyz[:, 2] <= r * (1 + 1e-9)
    walls = ((np.abs(xyz[:, 0] - r) <= tol) | (np.abs(L - r - xyz[:, 0]) <= tol)).astype(int) + \
        ((np.abs(xyz[:, 1] - r) <= tol) | (np.abs(W - r - xyz[:, 1]) <= tol)).astype(int)
    held = [k for k in range(n) if on_plate[k] or _supports(xyz, r, k, tol) + walls[k] >= 2]
    assert len(held) >= 0.99 * n  # on the plate, or on at least two supports (spheres below, walls)
    assert unheld(xyz, r, L, W) == []  # each held by what was there before it: gravity in its supports' cone


def test_deposited_bed_settles_in_lammps_like_a_poured_one(poured):
    """Same scene, both packings: statistics within the tolerances the README states."""
    s, p = poured
    d = build(make_scene(bed=small_bed_fields(thickness=0.25e-3, packing="deposited"),
                         laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]}))
    assert d.info["settled"] and d.info["packing"] == "deposited" and d.n == p.n
    sp, sd = p.info["stats"], d.info["stats"]
    assert abs(sd["packing_fraction"] - sp["packing_fraction"]) < 0.06, (sd, sp)
    assert abs(sd["mean_coordination"] - sp["mean_coordination"]) < 1.5, (sd, sp)
    assert 0.5 < sd["mean_overlap_over_radius"] / sp["mean_overlap_over_radius"] < 2.0
    pairs, delta = d.contacts()
    assert delta.max() < 0.02 * s.bed.particle_radius
    assert set(d.info["generation_wall_s"]) == {"placement", "settle", "total"}
    assert d.info["deposition"] == {"redropped_overlapping": 0, "redropped_unfinished": 0} and "deposition" not in p.info  # bed.json
    assert d.info["settle_time_s"] < p.info["settle_time_s"]  # it starts at rest: less to settle
    # under Cundall's damping of the net force (defined after gravity), and at rest by the pour's criterion
    assert d.info["pour"]["damping"] == SETTLE_DAMPING and "damping" not in p.info["pour"] and "asleep_at_s" not in p.info
    assert d.info["asleep_at_s"] is None or 0 < d.info["asleep_at_s"] < d.info["settle_time_s"]
    assert 0 < d.info["fastest_at_end_m_s"] < d.info["v_rest_m_s"] and 0 < p.info["fastest_at_end_m_s"]  # recorded in bed.json
    deck = (d.folder / "in.bed.lammps").read_text()
    assert deck.index("fix             gravity live") < deck.index("fix             settle_damping live damping/cundall 0.7 0.7")
    assert "damping/cundall" not in (p.folder / "in.bed.lammps").read_text()


def test_awake_spheres_are_the_movers_and_their_neighbours_within_reach():
    from slswf.engines.lammps.pour import AWAKE_REACH, awake_ids

    r = 50e-6
    gap = AWAKE_REACH * r
    # 0 moves; 1 touches it, 2 is just within reach of its surface, 3 just beyond; 4 touches 3
    xyz = np.array([[0.0, 0.0, r], [2 * r, 0.0, r], [0.0, 2 * r + 0.999 * gap, r],
                    [-(2 * r + 1.001 * gap), 0.0, r], [-(4 * r + 1.001 * gap), 0.0, r]])
    ids = np.array([11, 12, 13, 14, 15])
    moving = np.array([True, False, False, False, False])
    assert awake_ids(xyz, np.full(5, r), ids, moving).tolist() == [11, 12, 13]
    assert awake_ids(xyz, np.full(5, r), ids, np.zeros(5, bool)).tolist() == []
    moving[4] = True  # a second mover wakes its own neighbours, each ID once
    assert awake_ids(xyz, np.full(5, r), ids, moving).tolist() == [11, 12, 13, 14, 15]
    # polydisperse: reach is AWAKE_REACH mean radii from the surfaces; a big sphere (4 r) whose
    # centre is far beyond 2 mean radii + reach is awake by its surface, a small one (r / 2) just
    # beyond reach is not
    radius = np.array([r, 4 * r, r / 2, r, r, r])
    reach = AWAKE_REACH * radius.mean()
    xyz = np.array([[0.0, 0.0, 10 * r], [0.0, -(5 * r + 0.99 * reach), 10 * r], [0.0, 1.5 * r + 1.01 * reach, 10 * r],
                    [40 * r, 0, r], [50 * r, 0, r], [60 * r, 0, r]])
    moving = np.array([True, False, False, False, False, False])
    assert awake_ids(xyz, radius, np.arange(1, 7), moving).tolist() == [1, 2]


SLEEPY = dict(bed=small_bed_fields(thickness=0.4e-3, length=1.2e-3, width=1.2e-3, packing="deposited"),
              laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]})


def _record_sleep(monkeypatch) -> dict:
    """Patches the settle to record, when the spheres fall asleep: the centres, the movers, the awake
    IDs, and then (after a `run 0`, which builds the neighbour list as the next run would, and
    changes nothing: no step is taken) the granular pairs and how many atoms group live holds."""
    from slswf.engines.lammps import pour as pour_mod

    seen: dict = {}
    awake_ids, fall_asleep = pour_mod.awake_ids, pour_mod.fall_asleep

    def recording_ids(xyz, radius, ids, moving):
        seen["moving_ids"] = ids[moving].copy()
        return awake_ids(xyz, radius, ids, moving)

    def recording(lmp, awake):
        n = lmp.extract_setting("nlocal")
        ids = lmp.numpy.extract_atom("id")[:n].copy()
        seen["x"] = lmp.numpy.extract_atom("x")[:n][np.argsort(ids)].copy()
        seen["awake"] = awake.copy()
        count = fall_asleep(lmp, awake)
        lmp.commands_string("run 0 post no\nvariable n_live equal count(live)")
        seen["live"] = int(lmp.extract_variable("n_live"))
        ids = lmp.numpy.extract_atom("id")[:n].copy()  # (the set-up sorts the atoms)
        pairs = lmp.numpy.get_neighlist(lmp.find_pair_neighlist("granular"))
        seen["pairs"] = [(int(ids[i]), int(ids[j])) for i, js in pairs for j in js if j < n]
        return count

    monkeypatch.setattr(pour_mod, "awake_ids", recording_ids)
    monkeypatch.setattr(pour_mod, "fall_asleep", recording)
    return seen


def test_sleeping_spheres_keep_their_place_and_the_bed_is_the_fully_settled_one(tmp_path, monkeypatch):
    """Once 2 % or fewer move, the spheres at rest fall asleep: they stay where they were to the last
    bit, pairs of them leave the neighbour list, and the bed differs from one settled without
    sleep (every sphere integrated to the end) by less than 1e-3 of a radius (1.2e-4 measured)."""
    from slswf.engines.lammps import pour as pour_mod

    s = make_scene(**SLEEPY)
    seen = _record_sleep(monkeypatch)
    slept = build(s, cache=tmp_path / "slept")
    assert slept.info["settled"] and 0 < slept.info["asleep_at_s"] < slept.info["settle_time_s"]
    t_c = slept.info["pour"]["contact_time"]
    assert slept.info["settle_time_s"] >= slept.info["asleep_at_s"] + pour_mod.AWAKE_CONTACT_TIMES * t_c * (1 - 1e-9)
    assert slept.info["awake_particles"] == seen["live"] == len(seen["awake"]) < 0.1 * slept.n
    asleep = np.setdiff1d(np.arange(slept.n), seen["awake"] - 1)
    np.testing.assert_array_equal(slept.xyz[asleep], seen["x"][asleep])
    assert np.any(slept.xyz[seen["awake"] - 1] != seen["x"][seen["awake"] - 1])  # the awake ones settled on
    awake = set(seen["awake"].tolist())
    assert seen["pairs"] and all(i in awake or j in awake for i, j in seen["pairs"])  # no pair of sleepers

    monkeypatch.setattr(pour_mod, "ASLEEP_SHARE", 0.0)  # none falls asleep before all are at rest: no sleep
    full = build(s, cache=tmp_path / "full")
    assert full.info["settled"] and full.info["asleep_at_s"] is None and full.info["awake_particles"] == full.n
    shift = np.linalg.norm(slept.xyz - full.xyz, axis=1) / slept.radius
    assert 0 < shift.max() < 1e-3
    assert slept.info["stats"]["mean_coordination"] == pytest.approx(full.info["stats"]["mean_coordination"], abs=0.02)


def test_awake_spheres_settle_on_sleeping_ones_for_as_long_as_they_move(tmp_path, monkeypatch):
    """Asleep early (30 % still moving), the awake spheres settle on the sleepers for many checks:
    every sphere touching a mover is awake, the sleepers never move, and the settle ends with every
    sphere at rest."""
    from slswf.engines.lammps import pour as pour_mod

    monkeypatch.setattr(pour_mod, "ASLEEP_SHARE", 0.3)
    seen = _record_sleep(monkeypatch)
    b = build(make_scene(**SLEEPY), cache=tmp_path / "early")
    assert b.info["settled"] and b.info["fastest_at_end_m_s"] < b.info["v_rest_m_s"]
    t_c = b.info["pour"]["contact_time"]
    assert b.info["settle_time_s"] - b.info["asleep_at_s"] > 3 * pour_mod.SETTLE_CHECK_CONTACT_TIMES * t_c  # several checks asleep
    x0, movers = seen["x"], seen["moving_ids"] - 1
    gap = np.linalg.norm(x0[:, None, :] - x0[None, movers, :], axis=2) - b.radius[:, None] - b.radius[None, movers]
    touching = np.flatnonzero((gap <= 0).any(axis=1))
    assert len(movers) > 10 and set(touching + 1) <= set(seen["awake"].tolist())
    asleep = np.setdiff1d(np.arange(b.n), seen["awake"] - 1)
    np.testing.assert_array_equal(b.xyz[asleep], x0[asleep])


def test_a_polydisperse_deposited_bed_rests_no_sooner_than_its_heaviest_spheres_can_load(tmp_path):
    """The deposited spheres start at rest: no rest before 10 contact times of the heaviest sphere
    (the step and the contact time follow the lightest). With 10 of the lightest's, a 1-50 um bed
    was taken as settled at its first check, before any sphere had sped up to the rest speed."""
    b = build(make_scene(bed=small_bed_fields(radius_distribution="uniform", radius_min=20e-6, radius_max=60e-6,
                                              particle_radius=40e-6), laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]}),
              cache=tmp_path)
    t_c = b.info["pour"]["contact_time"]
    assert b.info["settle_min_s"] == pytest.approx(10 * t_c * (b.radius.max() / b.radius.min()) ** 1.5)
    assert b.info["settle_min_s"] > 40 * t_c and b.info["settled"] and b.info["settle_time_s"] >= b.info["settle_min_s"]


def test_far_from_awake_never_takes_a_sleeper_within_reach():
    """The far test bounds the gap from below: a sleeper it calls far is farther than the reach
    from every awake sphere (brute force, radii 10 to 60 um)."""
    rng = np.random.default_rng(3)
    xyz, radius = rng.uniform(0, 1e-3, (600, 3)), rng.uniform(10e-6, 60e-6, 600)
    awake = rng.random(600) < 0.05
    far = far_sleepers.far_from_awake(xyz, radius, awake, 100e-6)
    gap = np.linalg.norm(xyz[:, None] - xyz[None, awake], axis=2) - radius[:, None] - radius[None, awake]
    assert not far[awake].any() and far.sum() > 100
    assert (gap[far].min(axis=1) > 100e-6).all()
    assert far_sleepers.far_from_awake(xyz, radius, np.zeros(600, bool), 1.0).all()  # none awake: none near


def test_far_sleepers_taken_out_and_read_back_leave_the_bed_as_settled_with_them(tmp_path, monkeypatch):
    """The sleepers far from every awake sphere are taken out of LAMMPS and kept aside, and read back
    when the set is drawn again: on a small bed with the thresholds lowered (any number far, a reach
    of one radius, the set drawn again at every check, and every second drawing finding ten fewer far,
    so that ten are read back and taken out again), the sleepers keep their place to the bit, LAMMPS holds the atoms not
    taken out, and the bed is within 1e-3 r of the one settled with every sleeper in LAMMPS."""
    from slswf.engines.lammps import pour as pour_mod

    monkeypatch.setattr(pour_mod, "ASLEEP_SHARE", 0.3)  # asleep early: many checks with spheres taken out
    s = make_scene(**SLEEPY)
    kept = build(s, cache=tmp_path / "kept")
    assert kept.info["far_asleep"] == []  # a small bed: nothing taken out at the default FAR_MIN

    monkeypatch.setattr(far_sleepers, "FAR_MIN", 1)
    monkeypatch.setattr(far_sleepers, "FAR_REACH", 1.0)
    monkeypatch.setattr(far_sleepers, "REDRAW_AT", 0.0)
    far_from_awake, calls, in_lammps = far_sleepers.far_from_awake, [], []

    def every_second_fewer(xyz, radius, awake, reach):  # 10 far ones called near at every second drawing
        calls.append(1)
        far = far_from_awake(xyz, radius, awake, reach)
        if len(calls) % 2 == 0:
            far[np.flatnonzero(far)[:10]] = False
        return far

    draw = far_sleepers.FarSleepers.draw

    def counting(self, lmp, t, ids, x):  # and the sleepers in LAMMPS (read back or never out) where they fell asleep
        changed = draw(self, lmp, t, ids, x)
        in_lammps.append((lmp.get_natoms(), int(self.out.sum())))
        n = lmp.extract_setting("nlocal")
        now, there = lmp.numpy.extract_atom("id")[:n], lmp.numpy.extract_atom("x")[:n]
        sleeping = ~self.awake[now]
        np.testing.assert_array_equal(there[sleeping], seen["x"][now[sleeping] - 1])
        return changed

    monkeypatch.setattr(far_sleepers, "far_from_awake", every_second_fewer)
    monkeypatch.setattr(far_sleepers.FarSleepers, "draw", counting)
    seen = _record_sleep(monkeypatch)
    monkeypatch.chdir(tmp_path)  # a cache folder given relative to where slswf runs (LAMMPS runs in the bed's work folder)
    out = build(s, cache=Path("out"))
    events = out.info["far_asleep"]
    assert out.info["settled"] and len(events) >= 4 and out.n == kept.n
    assert events[0]["taken_out"] > 0.2 * out.n and events[0]["read_back"] == 0
    assert [e["read_back"] for e in events[1:4]] == [10, 0, 10]  # read back, taken out again, read back
    assert [e["taken_out"] - events[0]["taken_out"] for e in events[1:4]] == [-10, 0, -10]
    assert all(n + taken == out.n for n, taken in in_lammps)
    asleep = np.setdiff1d(np.arange(out.n), seen["awake"] - 1)
    np.testing.assert_array_equal(out.xyz[asleep], seen["x"][asleep])
    shift = np.linalg.norm(out.xyz - kept.xyz, axis=1) / out.radius
    assert shift.max() < 1e-3


def test_far_sleepers_are_drawn_again_once_an_awake_sphere_may_be_halfway_to_them(tmp_path, monkeypatch):
    """The set is drawn again when an awake sphere's travel since the last drawing, plus the fastest
    speed over one segment, reaches REDRAW_AT of the reach less the skin, and not before."""
    r, skin = 50e-6, 10e-6
    xyz = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [2e-3, 0.0, 0.0]])
    ids = np.array([1, 2, 3])
    fs = far_sleepers.FarSleepers(ids, xyz, np.full(3, r), np.array([1]), skin, tmp_path, 1000.0, (3e-3, 1e-3, 1e-3))
    fs.out[[2, 3]] = True
    fs.origin[1] = xyz[0]
    drawn = []
    monkeypatch.setattr(fs, "draw", lambda lmp, t, ids, x: drawn.append(t) or True)
    limit = far_sleepers.REDRAW_AT * (far_sleepers.FAR_REACH * r - skin)
    moved = xyz[:1] + [[0.6 * limit, 0.0, 0.0]]
    assert not fs.watch(None, 1.0, ids[:1], moved, 0.3 * limit / 1e-5, 1e-5) and drawn == []
    assert fs.watch(None, 2.0, ids[:1], moved, 0.5 * limit / 1e-5, 1e-5) and drawn == [2.0]
    fs.out[:] = False  # none out: nothing to watch
    assert not fs.watch(None, 3.0, ids[:1], moved + 1.0, 0.0, 1e-5) and drawn == [2.0]


def test_an_overlap_left_by_the_deposition_is_found():
    from slswf.core.deposition import overlapping

    xyz = np.array([[0.0, 0.0, 1.0], [1.9, 0.0, 1.0], [4.0, 0.0, 1.0], [6.0, 0.0, 1.0]])
    assert list(overlapping(xyz, np.ones(4))) == [1]  # 0 and 1 overlap by 0.1; 2 and 3 only touch


def test_radial_distribution_of_uniform_points_is_one_up_to_the_edges():
    """No structure, g = 1: the edge correction holds in a slab thinner than the reach (3 d)."""
    from slswf.core.packing import radial_distribution

    d = 100e-6
    hi = np.array([20 * d, 20 * d, 2.5 * d])
    xyz = np.random.default_rng(3).random((3000, 3)) * hi
    g = np.array(radial_distribution(xyz, np.full(3000, d / 2), (np.zeros(3), hi))["g"], float)
    assert abs(g.mean() - 1.0) < 0.03 and np.abs(g - 1.0).max() < 0.12, g


def test_radial_distribution_of_a_lattice_lies_at_its_neighbour_distances():
    from slswf.core.packing import BIN, radial_distribution

    d = 100e-6
    ijk = np.stack(np.meshgrid(np.arange(12), np.arange(12), np.arange(6), indexing="ij"), axis=-1).reshape(-1, 3)
    xyz = (ijk + 0.5) * d  # simple cubic, touching: neighbours at sqrt(1, 2, 3, 4, 5, 6, 8, 9) d
    rdf = radial_distribution(xyz, np.full(len(xyz), d / 2), (xyz.min(axis=0), xyz.max(axis=0)))
    shells = np.sqrt([1, 2, 3, 4, 5, 6, 8, 9])
    for r, g in zip(rdf["r_over_diameter"], rdf["g"]):
        assert (g > 0) == bool(np.any(np.abs(shells - r) <= BIN / 2)), (r, g)


def test_deposited_and_poured_beds_share_their_radial_distribution():
    """The deposited bed's g(r) against the pour's, on beds of ~640 particles: within the README's
    tolerance (RMS difference past the contact bin at most 0.2; two pours of different seeds
    differ by 0.08, the two packings by 0.11-0.13), while a lattice of the same spheres is far."""
    from slswf.core.packing import difference

    def bed(packing):
        return build(make_scene(bed=small_bed_fields(thickness=0.4e-3, length=1.2e-3, width=1.2e-3, packing=packing),
                                laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]}))

    p, d = bed("poured"), bed("deposited")
    gp, gd = p.info["radial_distribution"], d.info["radial_distribution"]  # recorded in bed.json
    assert gp["r_over_diameter"][0] == 1.0 and gp["r_over_diameter"][-1] == 3.0
    assert difference(gp, gd) < 0.2
    r = float(p.radius[0])
    ijk = np.stack(np.meshgrid(np.arange(12), np.arange(12), np.arange(4), indexing="ij"), axis=-1).reshape(-1, 3)
    lattice = (ijk + 0.5) * 2 * r
    gl = bed_mod.radial_distribution_below_surface(lattice, np.full(len(lattice), r), float(lattice[:, 2].max()) + r)
    assert difference(gp, gl) > 0.5


def test_deposition_brings_every_sphere_to_rest():
    """The hatch example's bed (2216 spheres): none is left mid-roll or dropped again for it. Before
    e58d38a two were left by MAX_MOVES, each after stalling on a roll along a side wall over a
    sphere standing on that wall (the roll on that sphere alone, a tie with the roll on it and the
    wall, made the wall in round-off a plane it headed through, so it stopped and started again);
    `unheld` finds exactly those two on the old code."""
    from slswf import scene
    from slswf.core.deposition import deposit

    s = scene.load(str(Path(__file__).resolve().parent.parent / "examples" / "pa12_hatch.toml"))
    rng = np.random.default_rng(s.seed)
    radii = bed_mod.sample_radii(s, rng)
    report: dict = {}
    xyz = deposit(radii, s.bed.length, s.bed.width, rng, report=report)
    assert report == {"redropped_overlapping": 0, "redropped_unfinished": 0}
    assert unheld(xyz, radii, s.bed.length, s.bed.width) == []  # (the 2 left mid-roll before were not held)


# a uniform 10-100 um bed: mean radius 5.5 x the smallest (80 particles); the viscous drag of slswf
# 0.2.1's settle, one gamma for every sphere, was unstable on the smallest until capped
WIDE = dict(bed=small_bed_fields(length=1.0e-3, width=0.6e-3, thickness=0.3e-3, radius_distribution="uniform",
                                 radius_min=10e-6, radius_max=100e-6, particle_radius=55e-6),
            laser={"path": [[0.5e-3, 0.3e-3], [0.2e-3, 0.3e-3]]})


@pytest.mark.slow
def test_a_deposited_bed_ten_to_one_settles():
    s = make_scene(**WIDE)
    r = bed_mod.sample_radii(s, np.random.default_rng(s.seed))
    assert r.mean() / r.min() > 5.3  # where the uncapped drag was unstable
    b = build(s)  # Cundall's damping is a share of each sphere's own force: no size sets a limit
    assert b.info["settled"] and b.n == len(r)
    pairs, delta = b.contacts()
    assert delta.max() < 0.05 * b.radius.min()


def test_a_bed_is_not_settled_under_mpi(tmp_path, monkeypatch):
    """Under mpiexec every rank would settle its own atoms and decide alone when they rest: one rank
    stopped early and a bed of its 92 of 200 spheres was cached (found by an adversarial run). An
    uncached bed is refused with exit-2 advice, and nothing is written; a cached one is read."""
    from slswf.core.errors import SceneError

    s = make_scene(bed=small_bed_fields(thickness=0.2e-3), laser={"path": [[0.1e-3, 0.3e-3], [0.5e-3, 0.3e-3]]})
    monkeypatch.setenv("PMI_SIZE", "2")
    monkeypatch.setenv("PMI_RANK", "1")
    with pytest.raises(SceneError, match="rank 1 of 2 under MPI: build it first without mpiexec") as e:
        build(s, cache=tmp_path / "cache")
    assert e.value.field == "bed" and not (tmp_path / "cache").exists()
    monkeypatch.delenv("PMI_SIZE")
    monkeypatch.delenv("PMI_RANK")
    b = build(s, cache=tmp_path / "cache")  # one process
    monkeypatch.setenv("PMI_SIZE", "2")
    monkeypatch.setenv("PMI_RANK", "1")
    assert build(s, cache=tmp_path / "cache").folder == b.folder  # cached: read under MPI too


def test_sigterm_while_a_bed_is_made_leaves_nothing_behind(tmp_path):
    """SIGTERM (a batch system's time limit, `kill`) during a bed's making: the process stops with
    exit 1 and says so, and the cache holds no work folder (its default action killed the process
    and left `bed-XXXX/`, 3.4 MB at 40 000 particles: found by an adversarial run). The bed is
    large enough (about 13 000 particles, seconds) to be killed while it is made."""
    import os
    import signal
    import subprocess
    import sys
    import time

    cache = tmp_path / "cache"
    env = dict(os.environ, SLSWF_CACHE=str(cache))
    proc = subprocess.Popen([sys.executable, "-m", "slswf.cli", "check", "--set", "bed.length=6e-3", "--set", "bed.width=4e-3",
                             "--set", "bed.max_particles=100000"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(cache.glob("beds/bed-*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert list(cache.glob("beds/bed-*")), "the bed's work folder never appeared"
    time.sleep(0.5)  # into the making (the deposition, or LAMMPS' settle)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "stopped by SIGTERM while a bed was being made" in err and "Traceback" not in err, err
    assert not list((cache / "beds").iterdir())  # neither a work folder nor a bed


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the exception lost in __del__, on purpose
def test_sigterm_in_a_work_folder_raises_and_says_whether_the_bed_was_kept(tmp_path, monkeypatch):
    """In-process, where SIGTERM has its default action: while the bed is made, Interrupted and the
    folder removed; once it was moved into the cache, Interrupted that says so (the bed kept); after
    the work, SIGTERM's default action is back. A second SIGTERM during the removal is ignored."""
    import os
    import signal

    from slswf.core.errors import Interrupted

    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    with pytest.raises(Interrupted, match="nothing of it was kept"):
        with bed_mod.work_folder(tmp_path) as work:
            (work / "bed.data").write_text("part of a bed")
            os.kill(os.getpid(), signal.SIGTERM)
    assert not work.exists() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    with pytest.raises(Interrupted, match="it is in the cache"):
        with bed_mod.work_folder(tmp_path) as work:
            work.rename(tmp_path / "stored")
            os.kill(os.getpid(), signal.SIGTERM)
    assert (tmp_path / "stored").is_dir() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

    class Finalised:  # LAMMPS' object is closed in its __del__: an exception raised there is lost
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(Interrupted, match="nothing of it was kept"):  # the stop is not lost: raised at the end
        with bed_mod.work_folder(tmp_path) as work:
            obj = Finalised()
            del obj
            (work / "bed.data").write_text("made on after the lost exception")
    assert not work.exists()
    removing = []
    real = bed_mod.shutil.rmtree

    def rmtree(path, **kw):  # a SIGTERM while the folder is removed: ignored, the removal finishes
        removing.append(signal.getsignal(signal.SIGTERM))
        os.kill(os.getpid(), signal.SIGTERM)
        real(path, **kw)

    monkeypatch.setattr(bed_mod.shutil, "rmtree", rmtree)
    with pytest.raises(RuntimeError, match="a failed making"):
        with bed_mod.work_folder(tmp_path) as work:
            raise RuntimeError("a failed making")
    assert removing == [signal.SIG_IGN] and not work.exists() and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

import math

import numpy as np
import pytest
from gap_synthetic import follow, push_targets, synthetic_pairs

from s2r_cli.errors import ConfigError, InputError, S2RError
from s2r_cli.gap import ExcludedEpisode, GapConfig, PairInput, compute_gap_report
from s2r_cli.metrics import discrete_frechet, project_onto_polyline, resample_by_arc_length

QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def _planar_push(rng, n_targets=65, z_low=0.025):
    """A push-like path in the plane x = 0.5 (so a shift along x is perpendicular to it)."""
    y = np.concatenate(
        [
            np.linspace(-0.1, -0.05, 20),
            np.full(10, -0.05),
            np.linspace(-0.05, 0.1, 25),
            np.full(10, 0.1),
        ]
    )
    z = np.concatenate(
        [
            np.linspace(0.3, 0.12, 20),
            np.linspace(0.12, z_low, 10),
            np.full(25, z_low),
            np.linspace(z_low, 0.15, 10),
        ]
    )
    xyz = np.column_stack([np.full(n_targets, 0.5), y[:n_targets], z[:n_targets]])
    xyz[:, 1] += rng.uniform(-0.05, 0.05)
    return np.column_stack([xyz, np.tile(QUAT, (len(xyz), 1))])


def _dense(targets, per_segment=30):
    s = np.linspace(0, 1, per_segment, endpoint=False)
    a, b = targets[:-1, :3], targets[1:, :3]
    pts = (a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    pts = np.vstack([pts, targets[-1:, :3]])
    return np.column_stack([pts, np.tile(QUAT, (len(pts), 1))])


def _pair(i, sim, real, task="push_left_red", **kw):
    chunk = np.concatenate([[0], np.arange(len(sim) - 1) // 8]).astype(np.int64)
    return PairInput(
        episode_id=i, task=task, instruction="push", sim_T_base_tcp=sim, sim_chunk_index=chunk,
        real_t_s=np.arange(len(real)) * 0.01, real_T_base_tcp=real, success=kw.pop("success", True), **kw,
    )  # fmt: skip


def _shift(poses, d):
    out = poses.copy()
    out[:, 0] += d
    return out


@pytest.mark.parametrize("d", [0.002, 0.01])
def test_known_answer_shifted_paths(d):
    rng = np.random.default_rng(0)
    pairs = []
    for i in range(5):
        sim = _planar_push(rng)
        pairs.append(_pair(i, sim, _shift(_dense(sim), d), baseline_t_s=np.arange(len(_dense(sim))) * 0.01,
                           baseline_T_base_tcp=_shift(_dense(sim), d / 4)))  # fmt: skip
    r = compute_gap_report(pairs)
    for row in (r.table.frechet, r.table.deviation, r.table.deviation_symmetric):
        for ph in ("reaching", "contact", "full"):
            ci = row.phase(ph)
            assert ci.n == 5
            assert ci.mean == pytest.approx(d, rel=1e-9)
            assert ci.half_width == pytest.approx(0.0, abs=1e-12)
    assert r.table.success.rate == 1.0
    dec = r.decomposition
    assert dec is not None and dec.n_paired == 5
    assert dec.baseline.deviation.full.mean == pytest.approx(d / 4, rel=1e-9)
    assert dec.deviation_difference.full.mean == pytest.approx(0.75 * d, rel=1e-9)
    assert dec.frechet_difference.contact.mean == pytest.approx(0.75 * d, rel=1e-9)
    for ci in r.per_chunk.total:
        assert ci.mean == pytest.approx(d, rel=1e-9)
    for ci in r.per_progress.total:
        assert ci.n == 0 or ci.mean == pytest.approx(d, rel=1e-9)


def test_matches_direct_metric_calls():
    pairs = synthetic_pairs(3, seed=4)
    cfg = GapConfig(spacing_m=0.003, contact_z_m=0.06)
    r = compute_gap_report(pairs, cfg)
    for p, e in zip(pairs, r.episodes, strict=True):
        sim = resample_by_arc_length(p.sim_T_base_tcp[:, :3], 0.003)
        real = resample_by_arc_length(p.real_T_base_tcp[:, :3], 0.003)
        assert e.total.full.frechet_m == pytest.approx(discrete_frechet(sim, real), rel=1e-12)
        contact = discrete_frechet(sim[sim[:, 2] <= 0.06], real[real[:, 2] <= 0.06])
        assert e.total.contact.frechet_m == pytest.approx(contact, rel=1e-12)
        d = project_onto_polyline(real, p.sim_T_base_tcp[:, :3]).distance
        assert e.total.full.dev_measured_to_ref_m == pytest.approx(d.mean(), rel=1e-12)
        assert e.total.reaching.dev_measured_to_ref_m == pytest.approx(
            d[real[:, 2] > 0.06].mean(), rel=1e-12
        )
        back = project_onto_polyline(sim, p.real_T_base_tcp[:, :3]).distance.mean()
        assert e.total.full.dev_ref_to_measured_m == pytest.approx(back, rel=1e-12)
        assert e.total.max_deviation_m == pytest.approx(d.max())
    # Table I entries are the means of the episode values
    vals = [e.total.contact.frechet_m for e in r.episodes]
    assert r.table.frechet.contact.mean == pytest.approx(np.mean(vals))


def test_empty_contact_phase_is_reported_not_nan():
    rng = np.random.default_rng(1)
    sim = _planar_push(rng, z_low=0.08)  # never goes below 5 cm
    r = compute_gap_report([_pair(0, sim, _dense(sim)), _pair(1, sim, _dense(sim))])
    assert r.table.frechet.contact.n == 0 and r.table.frechet.contact.mean is None
    assert r.table.frechet.contact.format() == "no samples"
    assert r.episodes[0].total.contact.frechet_m is None
    assert r.episodes[0].total.contact.dev_measured_to_ref_m is None
    assert any("contact phase: no samples" in n for n in r.notes)


def test_contact_in_sim_only_leaves_frechet_undefined_but_counts_directed_deviation():
    rng = np.random.default_rng(2)
    sim = _planar_push(rng)
    real = _dense(sim)
    real[:, 2] = np.maximum(real[:, 2], 0.07)  # the real arm never gets low
    e = compute_gap_report([_pair(0, sim, real)]).episodes[0]
    assert e.total.contact.frechet_m is None and e.total.contact.dev_measured_to_ref_m is None
    assert (
        e.total.contact.dev_ref_to_measured_m is not None
        and e.total.contact.dev_symmetric_m is None
    )


def test_one_episode_and_no_episode():
    rng = np.random.default_rng(3)
    sim = _planar_push(rng)
    r1 = compute_gap_report([_pair(0, sim, _shift(_dense(sim), 0.01))])
    assert r1.table.frechet.full.n == 1 and r1.table.frechet.full.half_width is None
    assert r1.table.frechet.full.format(100) == "1.00 (n=1)"
    r0 = compute_gap_report([])
    assert r0.table.n_episodes == 0 and r0.table.frechet.full.format() == "no samples"
    assert r0.table.success.rate is None and r0.decomposition is None and r0.objects is None


def test_excluded_episodes_count_in_success_rate_and_per_task():
    rng = np.random.default_rng(4)
    sim = _planar_push(rng)
    pairs = [_pair(i, sim, _dense(sim), task="push_left_red") for i in range(3)]
    excluded = [
        ExcludedEpisode(7, "push_left_red", "aborted: safety stop", success=False),
        ExcludedEpisode(8, None, "no expert with this id", success=None),
    ]
    r = compute_gap_report(pairs, excluded=excluded)
    assert (r.table.success.successes, r.table.success.n) == (3, 4)
    assert r.per_task[0].success.n == 4 and r.per_task[0].n_episodes == 3
    assert r.excluded == tuple(excluded)


def test_object_gap_and_push_direction():
    rng = np.random.default_rng(5)
    sim = _planar_push(rng)
    pairs = [
        _pair(0, sim, _dense(sim), task="push_left_red", object_final_sim=[0.5, 0.1, 0.025], object_final_real=[0.5, 0.08, 0.025]),
        _pair(1, sim, _dense(sim), task="push_right_blue", object_final_sim=[0.5, -0.1, 0.025, 0, 0, 0, 1], object_final_real=[0.53, -0.14, 0.025]),
    ]  # fmt: skip
    r = compute_gap_report(pairs)
    o0, o1 = r.episodes[0].object, r.episodes[1].object
    assert o0.along_push_m == pytest.approx(-0.02) and o0.error_xy_m == pytest.approx(0.02)
    assert o1.along_push_m == pytest.approx(0.04) and o1.error_xy_m == pytest.approx(0.05)
    assert r.objects.n == 2 and r.objects.error_xy.mean == pytest.approx(0.035)


def test_placement_error_correlates_with_deviation():
    rng = np.random.default_rng(6)
    sim = _planar_push(rng)
    pairs = [
        _pair(i, sim, _shift(_dense(sim), 0.002 * (i + 1)), placement_error_m=0.01 * (i + 1))
        for i in range(5)
    ]
    r = compute_gap_report(pairs)
    assert r.placement.n == 5
    assert r.placement.r_with_deviation_full == pytest.approx(1.0)
    assert r.placement.r_with_object_error_xy is None


def test_per_chunk_localises_a_local_deviation():
    rng = np.random.default_rng(7)
    sim = _planar_push(rng)
    real = _dense(sim, per_segment=10)
    seg = np.arange(len(real)) // 10  # target segment each dense point lies on
    chunk_of_point = np.minimum(seg // 8, 7)
    real[chunk_of_point == 5, 0] += 0.01  # only chunk 5 deviates, by 1 cm
    e = compute_gap_report([_pair(0, sim, real)]).episodes[0]
    per = np.array([np.nan if v is None else v for v in e.total.per_chunk_m])
    assert np.nanargmax(per) == 5
    assert per[5] > 0.005 and np.nanmax(np.delete(per, 5)) < 0.005


def test_report_is_invariant_to_the_recording_rate():
    rng = np.random.default_rng(8)
    targets, chunk = push_targets(np.array([0.5, 0.0]), 1.0)
    out = []
    for hz in (50.0, 500.0):
        t, real = follow(targets, np.random.default_rng(0), rate_hz=hz, noise_m=0.0)
        p = PairInput(0, "push_left_red", "", targets, chunk, t, real, True)
        out.append(compute_gap_report([p]).episodes[0].total)
    for ph in ("reaching", "contact", "full"):
        a, b = out[0].phase(ph), out[1].phase(ph)
        assert abs(a.frechet_m - b.frechet_m) <= 0.002
        assert abs(a.dev_measured_to_ref_m - b.dev_measured_to_ref_m) <= 0.002
    del rng


def test_bad_pairs_raise_s2r_errors():
    rng = np.random.default_rng(9)
    sim = _planar_push(rng)
    with pytest.raises(InputError, match="sim_T_base_tcp has shape"):
        _pair(0, sim[:, :3], _dense(sim))
    bad = _dense(sim)
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="real_T_base_tcp row 3 is not finite"):
        _pair(0, sim, bad)
    with pytest.raises(InputError, match="sim_chunk_index"):
        PairInput(0, "t", "", sim, np.zeros(3, dtype=int), [0.0], sim[:1], True)
    with pytest.raises(InputError, match="not sorted"):
        PairInput(0, "t", "", sim, np.zeros(len(sim), dtype=int), [0.0, -1.0], sim[:2], True)
    with pytest.raises(InputError, match="both baseline"):
        _pair(0, sim, _dense(sim), baseline_t_s=[0.0])
    with pytest.raises(InputError, match="two pairs"):
        compute_gap_report([_pair(0, sim, _dense(sim)), _pair(0, sim, _dense(sim))])
    with pytest.raises(ConfigError, match="spacing_m"):
        GapConfig(spacing_m=0.0)
    with pytest.raises(S2RError, match="confidence"):
        GapConfig(confidence=1.0)


def test_progress_callback_and_no_nan_anywhere():
    calls = []
    r = compute_gap_report(
        synthetic_pairs(4, seed=1), progress=lambda p: calls.append((p.done, p.total))
    )
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    for e in r.episodes:
        for ph in ("reaching", "contact", "full"):
            for v in vars(e.total.phase(ph)).values():
                assert v is None or (isinstance(v, int) or math.isfinite(v))


def test_push_displacement_separates_placement_from_the_push():
    rng = np.random.default_rng(10)
    sim = _planar_push(rng)
    p = _pair(
        0, sim, _dense(sim), task="push_left_red",
        object_init_sim=[0.5, 0.0, 0.025], object_final_sim=[0.5, 0.11, 0.025],
        object_init_real=[0.52, 0.0, 0.025], object_final_real=[0.52, 0.10, 0.025],
    )  # fmt: skip
    o = compute_gap_report([p]).episodes[0].object
    assert o.error_xy_m == pytest.approx(np.hypot(0.02, 0.01))  # placement + short push
    assert o.displacement_along_push_m == pytest.approx(-0.01)  # the push alone
    assert o.displacement_error_xy_m == pytest.approx(0.01)


def test_config_from_the_metrics_section():
    from s2r_cli.config import MetricsConfig

    cfg = GapConfig.from_metrics(MetricsConfig(spacing_m=0.005, contact_z_m=0.04), strict=True)
    assert (cfg.spacing_m, cfg.contact_z_m, cfg.strict) == (0.005, 0.04, True)
    with pytest.raises(ConfigError, match=r"metrics\.contact_z_m: .*got nan"):
        GapConfig(contact_z_m=float("nan"))

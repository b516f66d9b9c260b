"""Replay-based per-joint fallback on a standing robot: in double stance a knee's torque error is an internal force
between the legs that the one-tick torque map drowns in noise, but the 0.4-s window replay sees it; the fallback
fits the flagged joint's library effects by replay and names a concealed knee kp_scale within 20 %."""

import numpy as np
import pytest

from omnixtreme.mismatch.diagnose import diagnose
from omnixtreme.mismatch.effects import make_effect
from omnixtreme.mismatch.floating import FloatingExcitation
from omnixtreme.mismatch.plant import Plant
from omnixtreme.mismatch.simulate import simulate_recording


def test_floating_knee_kp_scale_named_by_replay_fallback():
    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=8.0),
                             [make_effect("kp_scale", plant.robot, ["left_knee_joint"], scale=0.6)], seed=22)
    report = diagnose(plant, rec).report
    top = report["effects"][0]
    assert top["effect"] == "kp_scale" and top["joints"] == ["left_knee_joint"]
    assert top["params"]["scale"][0] == pytest.approx(0.6, rel=0.2)
    lo, hi = top["ci"]["scale"][0]
    assert lo < top["params"]["scale"][0] < hi and not lo <= 1.0 <= hi


def _fallback_inputs(plant, rec):
    """What diagnose_floating hands the replay fallback, with no whole-body or torque-space claims."""
    from omnixtreme.mismatch.diagnose import DiagnoseConfig, Diagnosis
    from omnixtreme.mismatch.floating import FloatingReplayer, hf_noise
    from omnixtreme.mismatch.floating_diagnose import _twin_floor
    from omnixtreme.mismatch.replay import ReplayConfig

    cfg = DiagnoseConfig()
    fp = plant.floating_twin()
    rp = FloatingReplayer(fp, rec, ReplayConfig(cfg.floating_window_s), estimate=True)
    nwin = len(rp.starts)
    held = np.arange(nwin)[np.arange(nwin) % cfg.heldout_every == cfg.heldout_every - 1]
    train = np.setdiff1d(np.arange(nwin), held)
    var = {g: s ** 2 for g, s in hf_noise(rec).items()}
    floor = _twin_floor(rp, var, [], rp.run())
    return fp, rp, var, train, held, floor, cfg, Diagnosis(report={})


def test_fallback_names_a_one_joint_delay_the_whole_robot_pool_dilutes():
    """An arm joint's action delay that its own joint's replay shows plainly (training cost ~5 floor units, the
    delay removes most of it) changes the whole robot's summed replay cost (35 DOFs) by only ~13 %: a BIC on the pooled
    35-DOF cost (the earlier requirement) stayed above -10 and the delay went unnamed (seed-31 case 5). The
    fallback ranks by the per-DOF replay BIC and names it."""
    from omnixtreme.mismatch.fit import joint_costs, n_eff
    from omnixtreme.mismatch.floating_diagnose import _replay_joint_fallback

    plant = Plant()
    joint = "left_shoulder_roll_joint"
    effect = make_effect("action_delay", plant.robot, [joint], delay_s=0.008)
    rec = simulate_recording(plant, FloatingExcitation(duration_s=6.0), [effect], seed=6)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    j = rec.joint_names.index(joint)
    base, true = joint_costs(rp.run([], train), floor), joint_costs(rp.run([effect], train), floor)
    n = n_eff(len(train))
    assert n * np.log(true.sum() / base.sum()) + np.log(n) > -cfg.delta_bic  # the pooled BIC misses it
    assert base[6 + j] > 2.0 and true[6 + j] < 0.6 * base[6 + j]  # ... while its joint shows it plainly
    claims, _ = _replay_joint_fallback(fp, rp, var, [], [], train, held, floor, cfg, diag)
    assert [(c.effect, rec.joint_names[c.joint]) for c in claims] == [("action_delay", joint)]
    assert claims[0].params["delay_s"] == pytest.approx(0.008, rel=0.3)
    lo, hi = claims[0].ci["delay_s"]
    assert lo > 0.0


def test_damping_candidate_shrinks_its_own_floor():
    """Why the fallback measures a candidate against its own twin floor: on a clean standing recording a heavy
    damping gain on a stance ankle shrinks how that ankle's 0.4-s replay grows start-state noise (its floor), so
    against the nominal floor it would look like residual removed; a delay leaves the floor as it is."""
    from omnixtreme.mismatch.floating_diagnose import _twin_floor

    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=6.0), [], seed=5)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    j = 6 + rec.joint_names.index("right_ankle_pitch_joint")
    damped = [make_effect("kd_scale", plant.robot, ["right_ankle_pitch_joint"], scale=3.0)]
    delayed = [make_effect("action_delay", plant.robot, ["left_shoulder_roll_joint"], delay_s=0.008)]
    assert _twin_floor(rp, var, damped, rp.run(damped))[j] < 0.85 * floor[j]
    k = 6 + rec.joint_names.index("left_shoulder_roll_joint")
    assert _twin_floor(rp, var, delayed, rp.run(delayed))[k] == pytest.approx(floor[k], rel=0.05)


def test_ratio_gain_needs_no_calibrated_floor():
    """A fit whose joint sits below an overestimated floor: `excess_gain` sees nothing above the floor to remove,
    `ratio_gain` (per-window costs, each model against its own floor) reads the same share at any common floor
    scale, and one window that diverges by 10x the others does not decide it."""
    from omnixtreme.mismatch.floating_diagnose import excess_gain, ratio_gain

    before = np.array([0.8, 0.6, 0.9, 0.7, 80.0])  # floor units of a floor 1.5x too high in std; one wild window
    after = np.array([0.2, 0.15, 0.225, 0.175, 79.0])
    assert excess_gain(np.array([after[:4].mean()]), np.array([before[:4].mean()])) == 0.0
    assert ratio_gain(after, before) == pytest.approx(0.5)
    assert ratio_gain(after * 2.25, before * 2.25) == pytest.approx(0.5)  # the true floor: same share
    assert ratio_gain(before, before) == 0.0 and ratio_gain(1.2 * before, before) < 0.0


def test_linear_screen_ranks_the_mismatched_joint_first():
    """The fallback's linear screen (one finite-difference replay per joint and effect, Gauss-Newton cost a step
    removes) puts the concealed knee first without any threshold on its cost against the floor."""
    from omnixtreme.mismatch.fit import build_effects
    from omnixtreme.mismatch.floating_diagnose import _noise_residuals, _screen_scores

    plant = Plant()
    joint = "left_knee_joint"
    rec = simulate_recording(plant, FloatingExcitation(duration_s=6.0),
                             [make_effect("kp_scale", plant.robot, [joint], scale=0.6)], seed=22)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    joints = np.arange(len(rec.joint_names))
    effs, cur = (lambda cl: build_effects(plant.robot, cl)), rp.run([], train)
    score = _screen_scores(rp, plant.robot, effs, cur, train, floor, joints)
    assert rec.joint_names[int(np.argmax(score))] == joint
    assert score.max() > 3 * np.sort(score)[-2]
    noise = _noise_residuals(rp, var, [], cur, train, floor)
    whitened = _screen_scores(rp, plant.robot, effs, cur, train, floor, joints, noise)
    assert rec.joint_names[int(np.argmax(whitened))] == joint
    assert whitened.max() > 3 * np.sort(whitened)[-2]
    print("screen", np.sort(score)[-3:], "whitened", np.sort(whitened)[-3:])


def test_whitened_screen_is_a_chi_square_test_on_a_clean_recording():
    """On a recording without a concealed effect the whitened screen score of every joint is a chi-square draw
    with one degree of freedom (the best of 29 joints x 5 effects ~10), while the raw cost a step removes puts the
    stance legs' joints, along which the start-state noise grows, at many times that."""
    from omnixtreme.mismatch.fit import build_effects
    from omnixtreme.mismatch.floating_diagnose import _noise_residuals, _screen_scores

    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=6.0), [], seed=22)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    joints = np.arange(len(rec.joint_names))
    effs, cur = (lambda cl: build_effects(plant.robot, cl)), rp.run([], train)
    raw = _screen_scores(rp, plant.robot, effs, cur, train, floor, joints)
    noise = _noise_residuals(rp, var, [], cur, train, floor)
    whitened = _screen_scores(rp, plant.robot, effs, cur, train, floor, joints, noise)
    print("clean: raw", np.sort(raw)[-3:], "whitened", np.sort(whitened)[-3:])
    assert whitened.max() < 40
    assert raw.max() > 3 * whitened.max()


def test_fallback_tries_the_next_screened_joints_when_the_best_candidate_fails(monkeypatch):
    """Where the best candidate of the first FALLBACK_JOINTS screened joints fails the claim rules, the best one of
    the other fitted joint and then of each further screened joint is tried, in the screen's order, up to
    FALLBACK_MAX_JOINTS joints (a standing shoulder's delay ranked 4th behind three stance-leg joints)."""
    import omnixtreme.mismatch.floating_diagnose as fd

    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=3.0), [], seed=7)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    ranking = [20, 3, 11, 25, 0]  # screen order; the last one is beyond FALLBACK_MAX_JOINTS
    score = np.zeros(len(rec.joint_names))
    score[ranking] = np.arange(len(ranking), 0, -1)
    monkeypatch.setattr(fd, "_screen_scores",
                        lambda rp, robot, effs, cur, train, floor, joints, noise=None: score[joints])
    monkeypatch.setattr(fd, "FALLBACK_EFFECTS", ("kp_scale",))
    monkeypatch.setattr(cfg, "delta_bic", -1e9)  # every candidate is significant enough to be tested
    monkeypatch.setattr(fd, "FALLBACK_MIN_WHITENED", -np.inf)
    monkeypatch.setattr(fd, "FALLBACK_MIN_SCREEN", -np.inf)
    tried = []

    def claim(fp, rp, var, effs, joint_claims, c, *args):
        tried.append(c.joint)
        return ([c], [-1.0]) if len(tried) == 3 else None

    monkeypatch.setattr(fd, "_fallback_claim", claim)
    claims, _ = fd._replay_joint_fallback(fp, rp, var, [], [], train, held, floor, cfg, diag)
    assert sorted(tried[:2]) == sorted(ranking[:2]) and tried[2] == ranking[2]
    assert [c.joint for c in claims] == [ranking[2]]
    tried.clear()
    monkeypatch.setattr(fd, "_fallback_claim", lambda *a: tried.append(a[5].joint))
    assert fd._replay_joint_fallback(fp, rp, var, [], [], train, held, floor, cfg, diag) == ([], [])
    assert tried[2:] == ranking[2:fd.FALLBACK_MAX_JOINTS] and len(tried) == fd.FALLBACK_MAX_JOINTS
    # a further joint whose screen score is below FALLBACK_MIN_SCREEN is not fitted (ranking[3] scores 2)
    monkeypatch.setattr(fd, "FALLBACK_MIN_SCREEN", 2.5)
    tried.clear()
    assert fd._replay_joint_fallback(fp, rp, var, [], [], train, held, floor, cfg, diag) == ([], [])
    assert tried == tried[:2] + [ranking[2]] and len(tried) == 3
    assert any("1 further screened joint(s) not fitted" in n for n in diag.notes)


def test_fallback_tries_no_candidate_whose_whitened_gain_noise_alone_reaches(monkeypatch):
    """On a clean recording every fitted candidate's whitened gain stays below FALLBACK_MIN_WHITENED, so none is
    tried even where its training replay BIC would pass (the small encoder offsets that a standing leg's
    start-state noise favours)."""
    import omnixtreme.mismatch.floating_diagnose as fd

    plant = Plant()
    rec = simulate_recording(plant, FloatingExcitation(duration_s=3.0), [], seed=7)
    fp, rp, var, train, held, floor, cfg, diag = _fallback_inputs(plant, rec)
    monkeypatch.setattr(fd, "FALLBACK_EFFECTS", ("kp_scale", "encoder_offset"))
    monkeypatch.setattr(cfg, "delta_bic", -1e9)
    tried = []
    monkeypatch.setattr(fd, "_fallback_claim", lambda *a: tried.append(a[5]))
    assert fd._replay_joint_fallback(fp, rp, var, [], [], train, held, floor, cfg, diag) == ([], [])
    assert tried == []
    gains = [c["whitened_gain"] for c in diag.candidates if "whitened_gain" in c]
    # the first FALLBACK_JOINTS joints are fitted whatever their screen score; on clean data no further one
    assert len(gains) == 2 * fd.FALLBACK_JOINTS and max(gains) < fd.FALLBACK_MIN_WHITENED
    assert any("not tried, whitened gain below" in n for n in diag.notes)

"""Contact switching (schedule + measured force + ramps) on synthetic references."""

from __future__ import annotations

import numpy as np

from services.controller import tasks
from services.controller.assembly import WrenchLimits
from services.controller.config import ContactConfig
from services.controller.contact import (
    FREE_PITCH,
    HEEL_STRIP,
    SOLE,
    TOE,
    TOE_STRIP,
    ContactManager,
    FootDecision,
)
from services.controller.references import TickReference

MASS = 100.0
W = MASS * 9.81


def ref(support, progress=(0.0, 0.0), liftoff=(np.inf, np.inf), toe=(False, False), heel=(False, False)):
    return TickReference(mode=2, support=support, comdd=np.zeros(3), p_com=np.zeros(3), R_torso=np.eye(3),
                         swing=[None, None], swing_progress=np.array(progress, dtype=float),
                         cop=np.zeros((2, 2)), weight_left=None, liftoff_in_s=np.array(liftoff, dtype=float),
                         toe_off=toe, heel_strike=heel)


def test_touchdown_ramp_early_and_late():
    cfg = ContactConfig()
    cm = ContactManager(cfg, MASS, 0.3)
    d = cm.update(0.0, ref((True, True)), np.array([W / 2, W / 2]))
    assert d[0].in_contact and d[1].in_contact and d[0].fz_max > W
    # Scheduled lift-off of the right foot.
    d = cm.update(0.1, ref((True, False), progress=(0.0, 0.0)), np.array([W, 0.0]))
    assert not d[1].in_contact
    # Force during early swing is not a touchdown (a scuff).
    d = cm.update(0.2, ref((True, False), progress=(0.0, 0.3)), np.array([W, 200.0]))
    assert not d[1].in_contact
    # Early touchdown: force late in the swing -> contact, with a ramped Fz bound.
    d = cm.update(0.3, ref((True, False), progress=(0.0, 0.8)), np.array([W, 200.0]))
    assert d[1].in_contact and d[1].touchdown and cm.touchdown_count == 1
    assert d[1].fz_max < 0.1 * W
    d = cm.update(0.3 + cfg.ramp_s / 2, ref((True, False), progress=(0.0, 0.9)), np.array([W, 200.0]))
    assert d[1].in_contact and 0.3 * W < d[1].fz_max < 0.7 * W  # half way up the ramp
    d = cm.update(0.5, ref((True, True)), np.array([W, 200.0]))
    assert d[1].fz_max > W


def test_late_touchdown_reaches_then_times_out():
    cfg = ContactConfig()
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((True, False)), np.array([W, 0.0]))
    d = cm.update(0.5, ref((True, True)), np.array([W, 0.0]))  # scheduled, not measured
    assert not d[1].in_contact and d[1].late
    d = cm.update(0.5 + cfg.late_touchdown_timeout_s / 2, ref((True, True)), np.array([W, 0.0]))
    assert d[1].late
    d = cm.update(0.5 + cfg.late_touchdown_timeout_s / 2 + 0.01, ref((True, True)), np.array([W, 100.0]))
    assert d[1].in_contact and d[1].touchdown  # measured: contact
    cm2 = ContactManager(cfg, MASS, 0.3)
    cm2.update(0.0, ref((True, False)), np.array([W, 0.0]))
    cm2.update(0.5, ref((True, True)), np.array([W, 0.0]))
    d = cm2.update(0.5 + cfg.late_touchdown_timeout_s, ref((True, True)), np.array([W, 0.0]))
    assert d[1].in_contact  # timed out: taken as contact (ramped)


def test_liftoff_ramp_from_current_force_and_toe_off():
    cfg = ContactConfig(toe_off_free_pitch=False)  # the paper's toe push-off rule (default: pitch free)
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((True, True)), np.array([W / 2, W / 2]))
    d = cm.update(0.1, ref((True, True), liftoff=(np.inf, cfg.liftoff_ramp_s)), np.array([W / 2, W / 2]),
                  np.array([W / 2, 300.0]))
    assert d[1].fz_max == 300.0  # the ramp starts at the foot's current QP force
    d = cm.update(0.1, ref((True, True), liftoff=(np.inf, cfg.liftoff_ramp_s / 2)), np.array([W / 2, 150]),
                  np.array([W / 2, 150.0]))
    assert d[1].fz_max == cfg.fz_min + 0.5 * (300.0 - cfg.fz_min)
    d = cm.update(0.1, ref((True, True), toe=(False, True)), np.array([W / 2, W / 2]))
    assert d[1].angular == TOE and d[1].ref_x > 0.1 and d[1].cop[0] == d[1].ref_x  # toe push-off (II-E)


def test_heel_strike_moves_cop_from_heel_to_middle():
    cfg = ContactConfig(heel_support_length_m=0.0)  # the CoP cue over the whole sole (no heel support)
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((True, False)), np.array([W, 0.0]))
    d = cm.update(0.5, ref((True, True), heel=(False, True)), np.array([W, 100.0]))
    assert d[1].touchdown and d[1].cop[0] < -0.1  # at the heel
    d = cm.update(0.5 + cfg.heel_to_mid_s / 2, ref((True, True)), np.array([W, 300.0]))
    assert -0.1 < d[1].cop[0] < 0.0
    d = cm.update(0.5 + cfg.heel_to_mid_s + 0.01, ref((True, True)), np.array([W, 300.0]))
    assert d[1].cop[0] == 0.0


def test_only_support_foot_is_never_lifted_off():
    """A late touchdown (left foot scheduled down, not measured) when the schedule moves on to the
    right foot's swing: the right foot stays in contact, with no lift-off ramp, until the left lands."""
    cfg = ContactConfig()
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((False, True)), np.array([0.0, W]))  # left swinging
    d = cm.update(0.5, ref((True, True), liftoff=(np.inf, 0.05)), np.array([0.0, W]), np.array([0.0, W]))
    assert d[0].late and d[1].in_contact and d[1].fz_max > W  # no ramp: the right foot is the only support
    d = cm.update(0.6, ref((True, False), liftoff=(np.inf, -0.05)), np.array([0.0, W]))
    assert d[1].in_contact and d[1].liftoff_held and d[1].fz_max > W
    d = cm.update(0.61, ref((True, False)), np.array([200.0, W]))  # the left foot lands
    assert d[0].in_contact and d[0].touchdown
    # not in the landing tick: that schedule is the old plan's (the touchdown's replan decides)
    assert d[1].in_contact and d[1].liftoff_held
    d = cm.update(0.62, ref((True, False)), np.array([400.0, W]))
    assert not d[1].in_contact  # now the scheduled lift-off goes ahead


def test_free_pitch_toe_off_on_the_toe_strip():
    """II-E 2, the "more elegant approach": no pitch row, the CoP within the toe strip."""
    cfg = ContactConfig(toe_off_free_pitch=True, toe_support_length_m=0.03, toe_support_half_width_m=0.04)
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((True, True)), np.array([W / 2, W / 2]))
    d = cm.update(0.1, ref((True, True), toe=(False, True)), np.array([W / 2, W / 2]))
    assert d[1].angular == FREE_PITCH and d[1].ref_x == cm.x_toe
    assert d[1].cop_x_min == cm.x_toe - 0.03
    assert d[0].cop_x_min == cm.x_heel  # a flat foot: the whole sole
    assert (d[0].support, d[1].support) == (SOLE, TOE_STRIP)
    assert d[1].cop_y_abs_max == 0.04 and d[0].cop_y_abs_max == np.inf
    cm = ContactManager(ContactConfig(), MASS, 0.3)  # the default: the whole width
    cm.update(0.0, ref((True, True)), np.array([W / 2, W / 2]))
    d = cm.update(0.1, ref((True, True), toe=(False, True)), np.array([W / 2, W / 2]))
    assert d[1].cop_y_abs_max == np.inf


def test_heel_strike_support_holds_the_heel_with_pitch_free():
    """heel_support_length_m > 0: for heel_to_mid_s after a heel-strike touchdown the heel point is
    the reference, the pitch row is dropped and the CoP bounded to the heel strip; then a flat foot."""
    cfg = ContactConfig(heel_support_length_m=0.04)
    cm = ContactManager(cfg, MASS, 0.3)
    cm.update(0.0, ref((True, False)), np.array([W, 0.0]))
    d = cm.update(0.5, ref((True, True), heel=(False, True)), np.array([W, 100.0]))
    assert d[1].touchdown and d[1].angular == FREE_PITCH
    assert d[1].ref_x == cm.x_heel and d[1].cop[0] == cm.x_heel
    assert d[1].cop_x_max == cm.x_heel + 0.04 and d[1].cop_x_min == cm.x_heel
    assert d[0].cop_x_max == np.inf  # the other (flat) foot: the whole sole
    assert (d[0].support, d[1].support) == (SOLE, HEEL_STRIP)
    d = cm.update(0.5 + cfg.heel_to_mid_s + 0.01, ref((True, True)), np.array([W, 300.0]))
    assert d[1].cop_x_max == np.inf and d[1].angular != FREE_PITCH and d[1].support == SOLE


class _Tick:
    """What WrenchLimits.write reads of an assembly tick: the structure's buffers and the decisions."""

    def __init__(self, S, contacts, dec):
        self.S, self.contacts, self.dec = S, contacts, dec


def test_strip_wrench_cone_rows_follow_the_touching_strip():
    """contact.strip_wrench_cone: a foot on its toe strip gets the strip's cone rows in C_F, and the
    whole sole's again when it is flat; off (the default) every strip keeps the sole's cone."""
    L, Wd = 0.26, 0.13
    d_lo, d_hi = np.array([-0.12, -0.055]), np.array([0.12, 0.055])
    for on in (True, False):
        cfg = ContactConfig(strip_wrench_cone=on)
        lim = WrenchLimits(cfg, d_lo, d_hi, L, Wd)
        r1, rc = lim.r1, lim.r_cone
        C_F = np.zeros((2 * r1, 12))
        for k in range(2):
            C_F[r1 * k : r1 * (k + 1), 6 * k : 6 * k + 6] = lim.C1
        S = dict(C_F=C_F, support=[SOLE, SOLE], u_F_tick=np.tile(lim.u1, 2), l_F=np.tile(lim.l1, 2), pat=None)
        dec = [FootDecision(in_contact=True, fz_max=1000.0), FootDecision(in_contact=True, fz_max=1000.0)]
        dec[1].support, dec[1].cop_x_min = TOE_STRIP, 0.09
        lim.write(_Tick(S, (0, 1), dec))
        toe = tasks.contact_wrench_cone(cfg.toe_support_length_m + 2 * cfg.cop_margin_m, Wd, cfg.mu,
                                        x_centre=0.5 * (L - cfg.toe_support_length_m - 2 * cfg.cop_margin_m))
        np.testing.assert_array_equal(C_F[rc:r1, :6], lim.cones[SOLE])
        np.testing.assert_array_equal(C_F[r1 + rc :, 6:], toe if on else lim.cones[SOLE])
        assert C_F[r1 + tasks.ROW_COP_X_MIN, 8] == 0.09
        dec[1].support, dec[1].cop_x_min = SOLE, -np.inf
        lim.write(_Tick(S, (0, 1), dec))
        np.testing.assert_array_equal(C_F[r1 + rc :, 6:], lim.cones[SOLE])


def test_toe_push_off_bounds_the_cop_across_the_sole():
    """toe_support_half_width_m (0.04): on a toe push-off the CoP y rows of that foot bound |y| to it
    (Mx - y fz <= 0 with y = +0.04, >= 0 with y = -0.04); a flat foot keeps the sole's +-0.055."""
    d_lo, d_hi = np.array([-0.12, -0.055]), np.array([0.12, 0.055])
    lim = WrenchLimits(ContactConfig(), d_lo, d_hi, 0.26, 0.13)
    r1 = lim.r1
    C_F = np.zeros((2 * r1, 12))
    for k in range(2):
        C_F[r1 * k : r1 * (k + 1), 6 * k : 6 * k + 6] = lim.C1
    S = dict(C_F=C_F, support=[SOLE, SOLE], u_F_tick=np.tile(lim.u1, 2), l_F=np.tile(lim.l1, 2), pat=None)
    dec = [FootDecision(in_contact=True, fz_max=1000.0), FootDecision(in_contact=True, fz_max=1000.0)]
    dec[1].cop_y_abs_max = 0.04
    lim.write(_Tick(S, (0, 1), dec))
    assert (C_F[tasks.ROW_COP_Y_MAX, 2], C_F[tasks.ROW_COP_Y_MIN, 2]) == (-0.055, 0.055)
    assert (C_F[r1 + tasks.ROW_COP_Y_MAX, 8], C_F[r1 + tasks.ROW_COP_Y_MIN, 8]) == (-0.04, 0.04)
    wrench = lambda y: np.array([0.0, 0.0, 500.0, 500.0 * y, 0.0, 0.0])  # CoP (0, y)
    row = lambda w: C_F[r1 : r1 + 5, 6:] @ w
    assert row(wrench(0.039))[tasks.ROW_COP_Y_MAX] <= 0 and row(wrench(0.041))[tasks.ROW_COP_Y_MAX] > 0
    assert row(wrench(-0.039))[tasks.ROW_COP_Y_MIN] >= 0 and row(wrench(-0.041))[tasks.ROW_COP_Y_MIN] < 0
    dec[1].cop_y_abs_max = np.inf
    lim.write(_Tick(S, (0, 1), dec))
    assert (C_F[r1 + tasks.ROW_COP_Y_MAX, 8], C_F[r1 + tasks.ROW_COP_Y_MIN, 8]) == (-0.055, 0.055)

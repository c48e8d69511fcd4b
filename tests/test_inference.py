"""The numpy single-step path (armor_mav.inference) against the torch modules it copies."""

import numpy as np
import pytest
import torch

from armor_mav import models
from armor_mav.controllers import load_controller
from armor_mav.inference import NumpyPolicy, NumpyStudent


class StudentState:
    """The slow reference: a torch student stepped one observation at a time, LSTM state and O_{t-1} kept."""

    def __init__(self, student: models.StudentLSTM | models.TrackingStudent) -> None:
        self.student = student
        self.state: tuple[torch.Tensor, ...] | None = None
        self.prev: torch.Tensor | None = None

    def step(self, obs: torch.Tensor, prev_action: torch.Tensor | None = None) -> dict:
        """Advance one control step with raw O_t [12] and the action executed last step; returns the heads."""
        prev = obs if self.prev is None else self.prev
        x = self.student.step_input(obs, prev, prev_action)[None, None]
        out, self.state = self.student(x, self.state)
        self.prev = obs
        return {k: v[0, 0] for k, v in out.items()}


def _compare_over_flight(student, policy=None, keys=("mu", "logvar", "attack", "recon", "features"),
                         atol: float = 1e-5) -> NumpyStudent:
    """Step the torch and numpy students over 300 random observations; assert they agree."""
    ref, fast = StudentState(student), NumpyStudent(student)
    pol = NumpyPolicy(policy) if policy is not None else None
    rng = np.random.default_rng(0)
    a_prev = np.zeros(3, np.float32)
    for t in range(300):
        obs = (rng.standard_normal(12) * [5, 5, 5, 1, 1, 1, 0.2, 0.2, 3, 1, 1, 1]).astype(np.float32)
        with torch.no_grad():
            r = ref.step(torch.from_numpy(obs), torch.from_numpy(a_prev))
        f = fast.step(obs, a_prev)
        for k in keys:
            np.testing.assert_allclose(f[k], r[k].numpy(), atol=atol, rtol=1e-4, err_msg=f"{k} at step {t}")
        if pol is not None:
            with torch.no_grad():
                a_ref = policy(r["features"]).numpy()
            np.testing.assert_allclose(pol(f["features"]), a_ref, atol=1e-5, rtol=1e-4)
            a_prev = np.clip(a_ref, -1, 1).astype(np.float32)
        else:
            a_prev = rng.uniform(-1, 1, 3).astype(np.float32)
    if isinstance(student, models.TrackingStudent):
        np.testing.assert_allclose(fast.offset, ref.state[2][0].numpy(), atol=1e-3)
    return fast


def test_numpy_student_and_policy_match_torch_over_a_flight():
    torch.manual_seed(3)
    student = models.StudentLSTM(hidden=32, use_action=True).eval()
    fast = _compare_over_flight(student, models.Policy(2 * student.latent, 16).eval())
    fast.reset()
    assert not fast.h.any() and fast.prev is None


def test_shipped_armor_numpy_path_matches_torch():
    ctl = load_controller("armor")
    ref = StudentState(ctl.student)
    rng = np.random.default_rng(1)
    a_prev = torch.zeros(3)
    for _ in range(50):
        obs = rng.uniform(-5, 5, 12).astype(np.float32)
        a, info = ctl.act(obs)
        with torch.no_grad():
            out = ref.step(torch.from_numpy(obs), a_prev)
            a_ref = ctl.policy(out["features"]).clamp(-1, 1)
        np.testing.assert_allclose(a, a_ref.numpy(), atol=1e-5)
        a_prev = a_ref


def _tracking_student(seed: int = 3, all_options: bool = False) -> models.TrackingStudent:
    """A small TrackingStudent; ``all_options``: lagged actions, GPS-velocity head and attack gate (as shipped)."""
    torch.manual_seed(seed)
    s = models.TrackingStudent(hidden=32, lagged_actions=all_options, gps_velocity=all_options,
                               attack_gate=all_options).eval()
    with torch.no_grad():  # non-zero growth-rate head and open gates, so the running sums are exercised
        s.offset_rate.weight.normal_(0.0, 0.3)
        s.offset_rate.bias.normal_(0.0, 0.3)
        if all_options:
            s.priv_skip.weight.normal_(0.0, 0.1)
            s.gps_vel.weight.normal_(0.0, 0.1)
    return s


@pytest.mark.parametrize("all_options", [False, True])
def test_numpy_tracking_student_matches_torch_over_a_flight(all_options):
    student = _tracking_student(all_options=all_options)
    fast = _compare_over_flight(student, keys=("mu", "logvar", "attack", "recon", "features", "priv"), atol=2e-4)
    assert np.abs(fast.offset).max() > 0.01  # the running offset really moved
    fast.reset()
    assert not fast.offset.any()


def test_tracking_student_holds_a_position_jump_as_offset():
    """With the gate open and no growth, a 6 m jump of the reported position (a stair step) becomes a
    6 m offset estimate that is still there 20 s later, and the reconstruction stays on the true track."""
    student = models.TrackingStudent(hidden=16).eval()
    with torch.no_grad():
        student.offset_gate.weight.zero_()
        student.offset_gate.bias.fill_(30.0)  # sigmoid = 1
    fast = NumpyStudent(student)
    obs = np.zeros(12, np.float32)
    for t in range(660):
        obs[0] = 0.5 + (6.0 if t >= 30 else 0.0)  # hovering 0.5 m north of the goal; spoofed +6 m from 1 s
        f = fast.step(obs)
    assert abs(fast.offset[0] * 10.0 - 6.0) < 1e-3 and abs(fast.offset[1]) < 1e-6
    assert abs(f["recon"][0] * 10.0 - 0.5) < 1e-3  # the estimated true O_t: 0.5 m, not 6.5 m


def test_tracking_student_integrates_its_gps_velocity_estimate_into_position():
    """With gps_velocity and the jump gate shut, a GPS velocity-offset estimate of 1.2 m/s held for 10 s
    becomes a 12 m position offset (ungated: a GPS offset is the integral of its velocity offset)."""
    student = models.TrackingStudent(hidden=16, lagged_actions=True, gps_velocity=True).eval()
    with torch.no_grad():
        student.offset_gate.bias.fill_(-30.0)
        student.gps_vel.weight.zero_()
        student.gps_vel.bias.zero_()
        student.gps_vel.bias[0] = 1.2 / 3.0  # GPS velocity offset north = 1.2 m/s, in OBS_SCALE units
    fast = NumpyStudent(student)
    for _ in range(300):
        fast.step(np.zeros(12, np.float32))
    assert abs(fast.offset[0] * 10.0 - 12.0) < 1e-3 and abs(fast.offset[1]) < 1e-6


def test_tracking_student_chunked_forward_equals_whole_flight():
    """Training runs the student in truncated-BPTT chunks with the state carried: same outputs as one pass."""
    student = _tracking_student(all_options=True)
    x = torch.randn(2, 50, student.in_dim)
    with torch.no_grad():
        whole, _ = student(x)
        state, parts = None, []
        for s in range(0, 50, 7):
            out, state = student(x[:, s:s + 7], state)
            parts.append(out["features"])
    torch.testing.assert_close(torch.cat(parts, dim=1), whole["features"], atol=1e-4, rtol=1e-4)


def test_waypoint_switch_is_not_taken_for_a_spoofed_jump():
    """O_t is relative to the goal: when the daemon moves to the next waypoint it tells the controller, and
    a tracking student with its jump gate open then sees no position jump (without the call it would)."""
    from armor_mav.controllers import ArmorController

    student = models.TrackingStudent(hidden=16).eval()
    with torch.no_grad():
        student.offset_gate.bias.fill_(30.0)
    policy = models.Policy(2 * student.latent, 16).eval()
    offsets = []
    for tell in (True, False):
        ctl = ArmorController(student, policy)
        obs = np.zeros(12, np.float32)
        obs[0] = -2.0  # 2 m south of waypoint 1
        for _ in range(10):
            ctl.act(obs)
        if tell:
            ctl.goal_moved(np.array([10.0, 0.0, 0.0]) - np.array([20.0, 0.0, 0.0]))
        obs[0] = -12.0  # the same place, now 12 m south of waypoint 2
        for _ in range(10):
            ctl.act(obs)
        offsets.append(float(ctl._student.offset[0]) * 10.0)
    assert abs(offsets[0]) < 1e-4 and abs(offsets[1] + 10.0) < 1e-3, offsets

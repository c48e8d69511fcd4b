"""The numpy single-step path (armor_mav.inference) against the torch modules it copies."""

import numpy as np
import torch

from armor_mav import models
from armor_mav.controllers import StudentState, load_controller
from armor_mav.inference import NumpyPolicy, NumpyStudent


def test_numpy_student_and_policy_match_torch_over_a_flight():
    torch.manual_seed(3)
    student = models.StudentLSTM(hidden=32, use_action=True).eval()
    policy = models.Policy(2 * student.latent, 16).eval()
    ref, fast, pol = StudentState(student), NumpyStudent(student), NumpyPolicy(policy)
    rng = np.random.default_rng(0)
    a_prev = np.zeros(3, np.float32)
    for t in range(300):
        obs = (rng.standard_normal(12) * [5, 5, 5, 1, 1, 1, 0.2, 0.2, 3, 1, 1, 1]).astype(np.float32)
        with torch.no_grad():
            r = ref.step(torch.from_numpy(obs), torch.from_numpy(a_prev))
            a_ref = policy(r["features"]).numpy()
        f = fast.step(obs, a_prev)
        for k in ("mu", "logvar", "attack", "recon", "features"):
            np.testing.assert_allclose(f[k], r[k].numpy(), atol=1e-5, rtol=1e-4, err_msg=f"{k} at step {t}")
        np.testing.assert_allclose(pol(f["features"]), a_ref, atol=1e-5, rtol=1e-4)
        a_prev = np.clip(a_ref, -1, 1).astype(np.float32)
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

"""The fused C kernels compute what PyTorch computes: same logits, same gradients, same augmentation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tinydrive.nets import MODEL_NAMES, build
from tinydrive.train import kernels
from tinydrive.train.augment import AugmentConfig, apply_augment, draw_augment

pytestmark = pytest.mark.skipif(not kernels.available(), reason=f"kernels: {kernels.unavailable_reason()}")


def _torch_gradient(net, x, y, fused):
    net.train()
    for m in net.classifier:
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    loss = F.cross_entropy(net(torch.from_numpy(x).unsqueeze(1)), torch.from_numpy(y.astype(np.int64)))
    net.zero_grad()
    loss.backward()
    holder = build(net.name)
    with torch.no_grad():
        for target, source in zip(holder.parameters(), net.parameters()):
            target.copy_(source.grad)
    return fused.from_module(holder), loss.item()


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_fused_gradients_and_logits_equal_pytorch(name):
    rng = np.random.default_rng(0)
    x = rng.random((70, 143), dtype=np.float32)
    y = rng.integers(0, 7, 70).astype(np.int32)
    net = build(name, seed=5)
    fused = kernels.FusedNet(name)
    params = fused.from_module(net)
    expected, loss = _torch_gradient(net, x, y, fused)
    grads, losses, _ = fused.train_batches([params], [kernels.Batch(labels=y, x=x)], 0.0, [0], threads=2)
    np.testing.assert_allclose(grads[0], expected, rtol=1e-4, atol=1e-6)
    assert losses[0] / 70 == pytest.approx(loss, rel=1e-5)
    with torch.no_grad():
        reference = net.eval()(torch.from_numpy(x).unsqueeze(1)).numpy()
    np.testing.assert_allclose(fused.forward(params, x), reference, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_layout_conversion_round_trips(name):
    net = build(name, seed=2)
    fused = kernels.FusedNet(name)
    flat = fused.from_module(net)
    assert flat.size == sum(p.numel() for p in net.parameters()) == fused.n_params
    back = fused.to_module(flat, build(name, seed=9))
    assert all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), back.state_dict().values()))


def test_gradients_do_not_depend_on_how_the_batch_is_split_across_threads():
    rng = np.random.default_rng(1)
    x = rng.random((96, 143), dtype=np.float32)
    y = rng.integers(0, 7, 96).astype(np.int32)
    fused = kernels.FusedNet("vnn3")
    params = fused.from_module(build("vnn3", seed=0))
    one, _, _ = fused.train_batches([params], [kernels.Batch(labels=y, x=x)], 0.5, [42], threads=1)
    two, _, _ = fused.train_batches([params], [kernels.Batch(labels=y, x=x)], 0.5, [42], threads=2)
    np.testing.assert_allclose(one[0], two[0], rtol=1e-5, atol=1e-7)


def test_dropout_drops_about_half_and_is_seeded():
    rng = np.random.default_rng(2)
    x = rng.random((256, 143), dtype=np.float32)
    y = rng.integers(0, 7, 256).astype(np.int32)
    fused = kernels.FusedNet("vnn2")
    params = fused.from_module(build("vnn2", seed=0))
    batch = [kernels.Batch(labels=y, x=x)]
    a = fused.train_batches([params], batch, 0.5, [1])[0][0]
    b = fused.train_batches([params], batch, 0.5, [1])[0][0]
    c = fused.train_batches([params], batch, 0.5, [2])[0][0]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # For one sample, the FC weight-gradient row of a dropped input is zero. Of the rows that
    # are non-zero without dropout (the input feature is not ReLU-zero), about half vanish.
    one = [kernels.Batch(labels=y[:1], x=x[:1])]
    conv_params = 8 * 5 + 8

    def fc_rows(dropout, seed):
        grad = fused.train_batches([params], one, dropout, [seed])[0][0]
        return np.any(grad[conv_params:conv_params + 176 * 7].reshape(176, 7) != 0, axis=1)

    alive = fc_rows(0.0, 0)
    kept = np.mean([fc_rows(0.5, seed)[alive].mean() for seed in range(20)])
    assert alive.sum() > 50 and 0.4 < kept < 0.6


def test_the_c_augmentation_equals_the_numpy_reference():
    rng = np.random.default_rng(3)
    lines = rng.integers(0, 256, (300, 143)).astype(np.uint8)
    states = rng.integers(0, 7, 300)
    config = AugmentConfig(p_mirror=0.5, p_shift=0.7, p_exposure=0.7, p_gain=0.7, p_noise=0.7)
    params, new_states = draw_augment(states, rng, config)
    assert (params.flags & 1).any() and (params.flags & 2).any() and (params.sigma > 0).any()
    reference = apply_augment(lines, params, sample_base=10)
    fused = kernels.augment(lines, params.packed(), params.noise_seed, sample_base=10)
    np.testing.assert_allclose(fused, reference, atol=2e-6)
    assert reference.min() >= 0 and reference.max() <= 1


def test_the_portable_8_wide_build_passes_the_same_checks(tmp_path):
    """Machines without AVX-512 compile the 8-wide path: run this module's checks on that build."""
    import os
    import subprocess
    import sys

    import platform

    if os.environ.get("TINYDRIVE_KERNEL_CFLAGS"):
        pytest.skip("already running under a custom kernel build")
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the -mno-avx512f build is an x86-64 flag")
    env = dict(os.environ, TINYDRIVE_KERNEL_CFLAGS="-O2 -mno-avx512f -ffp-contract=fast",
               TINYDRIVE_CACHE=str(tmp_path))
    probe = subprocess.run([sys.executable, "-c", "from tinydrive.train import kernels; print(kernels.vector_width())"],
                           env=env, capture_output=True, text=True, check=True)
    assert probe.stdout.strip() == "8"
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
                             "not portable"], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-2000:]

"""The fused C kernels compute what PyTorch computes: same logits, same gradients, same augmentation, same masks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tinydrive.nets import MODEL_NAMES, build
from tinydrive.train import kernels
from tinydrive.train.augment import AugmentConfig, apply_augment, draw_augment
from tinydrive.train.engines import dropout_masks

pytestmark = pytest.mark.skipif(not kernels.available(), reason=f"kernels: {kernels.unavailable_reason()}")


def _torch_gradient(net, x, y, fused, masks=None):
    """PyTorch autograd's gradient (kernel layout) and mean loss of float inputs, dropout as given masks."""
    net.train()
    for m in net.classifier:
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    inputs = torch.from_numpy(x).unsqueeze(1)
    if masks is None:
        logits = net(inputs)
    else:  # a dense network (vnn2: one dropout + FC), the mask applied by hand
        features = net.features(inputs).flatten(1) * torch.from_numpy(masks)
        logits = net.classifier[2](features)
    loss = F.cross_entropy(logits, torch.from_numpy(y.astype(np.int64)))
    net.zero_grad()
    loss.backward()
    holder = build(net.name)
    with torch.no_grad():
        for target, source in zip(holder.parameters(), net.parameters()):
            target.copy_(source.grad)
    return fused.from_module(holder), loss.item()


def _kernel_gradient(fused, params, lines, y, aug=None, dropout=0.0, seed=0, threads=2):
    """The kernels' gradient of one batch, read off one plain SGD step (lr 1, no momentum or decay)."""
    if aug is None:
        aug, _ = draw_augment(y, np.random.default_rng(0), AugmentConfig(enabled=False))
    before = params.copy()
    after = [params.copy()]
    step = fused.sgd_step(after, [np.zeros_like(params)], [fused.transpose(params)],
                          [kernels.Batch(labels=y, lines=lines, aug=aug.packed(), noise_seed=aug.noise_seed)],
                          dropout, [seed], lr=1.0, momentum=0.0, weight_decay=0.0, nesterov=False, threads=threads)
    losses, correct = step.result()
    return before - after[0], losses[0] / len(y)


def _lines(rng, n):
    return rng.integers(0, 256, (n, 143)).astype(np.uint8), rng.integers(0, 7, n).astype(np.int32)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_fused_gradients_and_logits_equal_pytorch(name):
    rng = np.random.default_rng(0)
    lines, y = _lines(rng, 70)
    x = lines.astype(np.float32) / 255.0
    net = build(name, seed=5)
    fused = kernels.FusedNet(name)
    params = fused.from_module(net)
    expected, loss = _torch_gradient(net, x, y, fused)
    grad, mean_loss = _kernel_gradient(fused, params, lines, y)
    np.testing.assert_allclose(grad, expected, rtol=1e-3, atol=2e-6)
    assert mean_loss == pytest.approx(loss, rel=1e-5)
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
    lines, y = _lines(rng, 96)
    aug, _ = draw_augment(y, rng, AugmentConfig())
    fused = kernels.FusedNet("vnn3")
    params = fused.from_module(build("vnn3", seed=0))
    one, _ = _kernel_gradient(fused, params, lines, y, aug, dropout=0.5, seed=42, threads=1)
    two, _ = _kernel_gradient(fused, params, lines, y, aug, dropout=0.5, seed=42, threads=2)
    np.testing.assert_allclose(one, two, rtol=1e-5, atol=1e-7)


def test_the_kernels_drop_what_dropout_masks_says_and_about_half():
    """The C masks are tinydrive.train.engines.dropout_masks (which the torch engine uses): PyTorch
    autograd with those masks gives the kernels' gradient; another seed gives another gradient."""
    rng = np.random.default_rng(2)
    lines, y = _lines(rng, 256)
    net = build("vnn2", seed=0)
    fused = kernels.FusedNet("vnn2")
    params = fused.from_module(net)
    dense = next(i for i, shape in enumerate(fused.shapes) if shape.in_size == 176)
    masks = dropout_masks(7, 256, dense, 176, 0.5)
    assert abs((masks == 0).mean() - 0.5) < 0.02
    torch_order = masks.reshape(256, 22, 8).transpose(0, 2, 1).reshape(256, 176)  # (position, channel) -> PyTorch
    expected, _ = _torch_gradient(net, lines.astype(np.float32) / 255.0, y, fused, torch_order)
    grad, _ = _kernel_gradient(fused, params, lines, y, dropout=0.5, seed=7)
    np.testing.assert_allclose(grad, expected, rtol=1e-3, atol=2e-6)
    other, _ = _kernel_gradient(fused, params, lines, y, dropout=0.5, seed=8)
    assert not np.allclose(grad, other, atol=1e-4)


def test_the_c_augmentation_equals_the_numpy_reference():
    """Training from uint8 lines augmented in C gives PyTorch's gradient on apply_augment's inputs."""
    rng = np.random.default_rng(3)
    lines, y = _lines(rng, 300)
    config = AugmentConfig(p_mirror=0.5, p_shift=0.7, p_exposure=0.7, p_gain=0.7, p_noise=0.7)
    params_aug, new_y = draw_augment(y, rng, config)
    new_y = new_y.astype(np.int32)
    assert (params_aug.flags & 1).any() and (params_aug.flags & 2).any() and (params_aug.sigma > 0).any()
    reference = apply_augment(lines, params_aug)
    assert reference.min() >= 0 and reference.max() <= 1
    net = build("vnn1", seed=1)
    fused = kernels.FusedNet("vnn1")
    expected, loss = _torch_gradient(net, reference, new_y, fused)
    grad, mean_loss = _kernel_gradient(fused, fused.from_module(net), lines, new_y, params_aug)
    np.testing.assert_allclose(grad, expected, rtol=1e-3, atol=2e-6)
    assert mean_loss == pytest.approx(loss, rel=1e-5)
    plain, _ = _kernel_gradient(fused, fused.from_module(net), lines, new_y)
    assert not np.allclose(plain, expected, atol=1e-4)  # the augmentation did change the inputs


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

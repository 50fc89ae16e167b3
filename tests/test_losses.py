"""The losses on hand-computed tensors (docs/reference.md §6): mse, tv_mse, its floor and normalisation."""

from __future__ import annotations

import pytest
import torch
from omegaconf import OmegaConf

from motorsweep.losses import (
    LOSSES,
    MSEConfig,
    TVMSEConfig,
    loss_config,
    make_loss,
    mse,
    total_variation,
    tv_mse,
)
from motorsweep.paths import CONF_DIR

# Three one-channel target windows of length W = 4, one per shape the loss must weight:
#   flat  0.5 0.5 0.5 0.5   TV 0
#   ramp  0.0 0.1 0.2 0.3   TV 0.3
#   step  0.0 0.0 1.0 1.0   TV 1
F64 = torch.float64
Y = torch.tensor([[[0.5, 0.5, 0.5, 0.5]], [[0.0, 0.1, 0.2, 0.3]], [[0.0, 0.0, 1.0, 1.0]]], dtype=F64)
# Errors pred - y, chosen so the windowed squared errors are simple:
#   flat: 1 everywhere            -> se = 1
#   ramp: 0.2 at the first step   -> se = 0.04 / 4 = 0.01
#   step: 0.5 at the last step    -> se = 0.25 / 4 = 0.0625
E = torch.tensor([[[1.0, 1.0, 1.0, 1.0]], [[0.2, 0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0, 0.5]]], dtype=F64)
PRED = Y + E
SE = torch.tensor([1.0, 0.01, 0.0625], dtype=torch.float64)


def close(a: torch.Tensor, b: float) -> bool:
    return abs(float(a) - b) < 1e-12


def test_total_variation_flat_ramp_step():
    assert torch.allclose(total_variation(Y)[:, 0], torch.tensor([0.0, 0.3, 1.0], dtype=torch.float64))
    # Up and down both count: 0 -> 1 -> 0 has TV 2; a single sample has TV 0.
    assert float(total_variation(torch.tensor([[[0.0, 1.0, 0.0]]]))) == 2.0
    assert float(total_variation(torch.tensor([[[3.0]]]))) == 0.0


def test_mse_equals_torch():
    g = torch.Generator().manual_seed(0)
    pred, y = torch.randn(5, 2, 7, generator=g), torch.randn(5, 2, 7, generator=g)
    assert torch.allclose(mse(pred, y), torch.nn.functional.mse_loss(pred, y))
    assert close(mse(PRED, Y), float(SE.mean()))


def test_raw_paper_formula():
    # floor 0, no normalisation: (1/N) sum_i TV_i * se_i = (0*1 + 0.3*0.01 + 1*0.0625) / 3
    assert close(tv_mse(PRED, Y, floor=0.0, normalise=False), (0.0 + 0.003 + 0.0625) / 3)


def test_floor_lifts_flat_window():
    # The flat window's weight 0 becomes the floor 0.01: (0.01*1 + 0.003 + 0.0625) / 3
    assert close(tv_mse(PRED, Y, floor=0.01, normalise=False), (0.01 + 0.003 + 0.0625) / 3)
    # A floor above a window's TV replaces it (ramp 0.3 -> 0.5), a larger TV is kept (step 1).
    assert close(tv_mse(PRED, Y, floor=0.5, normalise=False), (0.5 * 1 + 0.5 * 0.01 + 1 * 0.0625) / 3)


def test_normalisation_divides_by_batch_mean_weight():
    # weights (0.01, 0.3, 1), mean 1.31/3: loss = mean(w*se) / mean(w) = 0.0755 / 1.31
    assert close(tv_mse(PRED, Y, floor=0.01, normalise=True), 0.0755 / 1.31)
    # The defaults are floor 0.01 and normalise true.
    assert close(tv_mse(PRED, Y), 0.0755 / 1.31)


def test_equal_weights_normalised_is_mse():
    # Every window a ramp of the same TV: the normalised weights are all 1, so tv_mse == mse.
    g = torch.Generator().manual_seed(1)
    y = torch.linspace(0, 1, 6).repeat(4, 2, 1)
    pred = y + 0.1 * torch.randn(4, 2, 6, generator=g)
    assert torch.allclose(tv_mse(pred, y), mse(pred, y))
    # Without a floor, normalised weights do not depend on the target's scale (the raw ones do).
    assert torch.allclose(tv_mse(3 * PRED, 3 * Y, floor=0.0) / 9, tv_mse(PRED, Y, floor=0.0))
    assert not torch.allclose(tv_mse(3 * PRED, 3 * Y, 0.0, False) / 9, tv_mse(PRED, Y, 0.0, False))


def test_all_flat_batch_with_zero_floor_is_zero_not_nan():
    y = torch.zeros(2, 1, 5)
    pred = torch.ones(2, 1, 5, requires_grad=True)
    loss = tv_mse(pred, y, floor=0.0, normalise=True)
    assert float(loss.detach()) == 0.0
    loss.backward()
    assert torch.all(pred.grad == 0)


def test_multichannel_averages_over_samples_and_channels():
    # Channel 0 = the three windows above, channel 1 = their errors swapped in order: 6 (sample, channel)
    # pairs, all weighted raw.
    y = torch.cat([Y, Y.flip(0)], dim=1)  # (3, 2, 4)
    pred = torch.cat([PRED, PRED.flip(0)], dim=1)
    raw = (0.0 + 0.003 + 0.0625) * 2 / 6
    assert close(tv_mse(pred, y, floor=0.0, normalise=False), raw)


def test_per_target_normalises_each_channel_apart():
    # two channels, the second with 10x the first's TV and 2x its errors: normalised together the second
    # weighs 10x the first (a multi-output model's targets weighed against each other); per target each
    # channel's weights have mean 1, so the channels weigh equally, as in mse
    y = torch.cat([Y, 10 * Y], dim=1)  # (3, 2, 4)
    pred = y + torch.cat([E, 2 * E], dim=1)
    one = float(tv_mse(PRED, Y, floor=0.0))  # channel 1 alone; channel 2 alone is 4x that
    assert close(tv_mse(pred, y, floor=0.0, per_target=True), (one + 4 * one) / 2)
    assert close(tv_mse(pred, y, floor=0.0), 41 / 11 * one)  # (w + 10 w * 4) / (w + 10 w)
    assert close(tv_mse(PRED, Y, per_target=True), float(tv_mse(PRED, Y)))  # one channel: no change
    from motorsweep.losses import loss_sums, whole_set_value

    num, den = loss_sums(make_loss({"name": "tv_mse", "floor": 0.0, "per_target": True}))(pred, y)
    assert num.shape == den.shape == (2,)
    assert whole_set_value(num.numpy(), den.numpy()) == pytest.approx(2.5 * one, rel=1e-12)


def test_middle_value_mode():
    # pred (B, C) is compared with y[..., W//2] = index 2 for W = 4: flat 0.5, ramp 0.2, step 1.0;
    # the weight is still the whole window's TV (0, 0.3, 1).
    pred = torch.tensor([[0.5], [0.4], [0.0]], dtype=torch.float64)  # errors 0, 0.2, -1
    assert close(mse(pred, Y), (0.0 + 0.04 + 1.0) / 3)
    assert close(tv_mse(pred, Y, floor=0.0, normalise=False), (0.0 + 0.3 * 0.04 + 1.0 * 1.0) / 3)
    # Odd W = 5: the middle is index 2 of 0..4.
    y5 = torch.arange(5.0).reshape(1, 1, 5)
    assert float(mse(torch.tensor([[3.0]]), y5)) == 1.0
    assert float(tv_mse(torch.tensor([[3.0]]), y5, floor=0.0, normalise=False)) == 4.0


def test_gradients_flow_to_pred_not_through_weights():
    pred = PRED.clone().requires_grad_(True)
    y = Y.clone().requires_grad_(True)
    tv_mse(pred, y, floor=0.01, normalise=True).backward()
    # d/dpred of mean_i(w_i * mean_t e^2) = w_i * 2 e / (N * W) with w the normalised weights, constants.
    w = torch.tensor([0.01, 0.3, 1.0], dtype=torch.float64) / (1.31 / 3)
    expected = w.reshape(3, 1, 1) * 2 * E / (3 * 4)
    assert torch.allclose(pred.grad, expected)
    # The target only enters through the squared error (weights are detached): grad_y = -grad_pred.
    assert torch.allclose(y.grad, -pred.grad)


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_both_losses_work_for_both_output_modes(name):
    fn = make_loss({"name": name})
    y = torch.randn(8, 1, 20)
    for pred in (torch.randn(8, 1, 20, requires_grad=True), torch.randn(8, 1, requires_grad=True)):
        loss = fn(pred, y)
        assert loss.dim() == 0 and torch.isfinite(loss)
        loss.backward()
        assert pred.grad is not None and torch.any(pred.grad != 0)


def test_follows_pred_dtype():
    assert tv_mse(PRED.float(), Y).dtype == torch.float32
    assert mse(PRED, Y.float()).dtype == torch.float64


@pytest.mark.parametrize(
    "pred_shape, y_shape",
    [
        ((3, 1, 5), (3, 1, 4)),  # window length
        ((3, 2), (3, 1, 4)),  # channels, middle-value mode
        ((2, 1, 4), (3, 1, 4)),  # batch
        ((3,), (3, 1, 4)),  # pred rank
        ((3, 1), (3, 4)),  # y_window not a window
    ],
)
def test_shape_mismatch_names_the_shapes(pred_shape, y_shape):
    for fn in (mse, tv_mse):
        with pytest.raises(ValueError) as err:
            fn(torch.zeros(pred_shape), torch.zeros(y_shape))
        msg = str(err.value)
        assert str(tuple(pred_shape)) in msg or str(tuple(y_shape)) in msg


def test_yaml_configs_are_the_defaults():
    # the dataclasses have no defaults: a mapping's missing options come from conf/loss/<name>.yaml
    for name, cls in (("mse", MSEConfig), ("tv_mse", TVMSEConfig)):
        cfg = OmegaConf.load(CONF_DIR / "loss" / f"{name}.yaml")
        assert loss_config(cfg) == loss_config({"name": name}) and isinstance(loss_config(cfg), cls)
    assert loss_config({"name": "tv_mse", "floor": 0.5}) == TVMSEConfig("tv_mse", 0.5, True, False)
    fn = make_loss(OmegaConf.load(CONF_DIR / "loss" / "tv_mse.yaml"))
    assert fn.func is tv_mse and fn.keywords == {"floor": 0.01, "normalise": True, "per_target": False}
    raw = make_loss({"name": "tv_mse", "floor": 0, "normalise": False})
    assert close(raw(PRED, Y), (0.0 + 0.003 + 0.0625) / 3)


def test_config_errors_name_what_is_wrong():
    with pytest.raises(ValueError, match="flor"):
        make_loss({"name": "tv_mse", "flor": 0.1})
    with pytest.raises(ValueError, match="floor"):
        make_loss({"name": "mse", "floor": 0.1})  # mse has no options
    with pytest.raises(ValueError, match="mse, tv_mse"):
        make_loss({"name": "mae"})
    with pytest.raises(ValueError, match="name"):
        make_loss({"floor": 0.1})
    with pytest.raises(ValueError, match="floor"):
        make_loss({"name": "tv_mse", "floor": "a lot"})
    with pytest.raises(ValueError, match=">= 0"):
        make_loss({"name": "tv_mse", "floor": -1.0})


def test_follows_pred_device():
    # The meta device stands in for CUDA here: any tensor made on the CPU inside a loss would fail.
    devices = ["meta"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        for pred_shape in ((4, 2, 10), (4, 2)):
            pred = torch.ones(pred_shape, device=device, requires_grad=True)
            y = torch.ones(4, 2, 10, device=device)
            for fn in (mse, tv_mse):
                loss = fn(pred, y)
                assert loss.device.type == device and loss.shape == ()
                loss.backward()
                assert pred.grad.device.type == device


class _Offset(torch.nn.Module):
    """A 'model' whose prediction is its input plus fixed errors per window: pred = x + err[x's index]."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, :1] + x[:, 1:]


def _batches(pred_err: torch.Tensor, y: torch.Tensor, sizes: list[int]):
    """(x, y) batches with x = cat[y, err] on the channel axis, cut into `sizes` pieces."""
    x = torch.cat([y, pred_err], dim=1)
    out, i = [], 0
    for n in sizes:
        out.append((x[i : i + n], y[i : i + n]))
        i += n
    return out


@pytest.mark.parametrize("name", ["mse", "tv_mse"])
def test_validation_loss_is_the_whole_set_value_for_any_batching(name):
    from motorsweep.train.loop import mean_loss

    y, err = Y.float(), (PRED - Y).float()
    loss_fn = make_loss({"name": name, **({"floor": 0.01} if name == "tv_mse" else {})})
    whole = float(loss_fn(y + err, y))  # the three windows in one batch
    for sizes in ([3], [1, 2], [2, 1], [1, 1, 1]):
        got = mean_loss(_Offset(), loss_fn, _batches(err, y, sizes), torch.device("cpu"))
        assert got == pytest.approx(whole, rel=1e-6), sizes
    if name == "tv_mse":
        # sum w*se / sum w by hand: weights max(TV, 0.01) = 0.01, 0.3, 1; se = 1, 0.01, 0.0625
        assert whole == pytest.approx((0.01 * 1 + 0.3 * 0.01 + 1 * 0.0625) / 1.31, rel=1e-6)
        # the mean of per-batch values (what validation used to report) is another number
        per_batch = [float(loss_fn(yb + xb[:, 1:], yb)) for xb, yb in _batches(err, y, [1, 2])]
        assert (per_batch[0] * 1 + per_batch[1] * 2) / 3 != pytest.approx(whole, rel=1e-3)


def test_whole_set_tv_mse_without_normalisation_divides_by_the_count():
    from motorsweep.losses import loss_sums

    sums = loss_sums(make_loss({"name": "tv_mse", "normalise": False, "floor": 0.0}))
    num, den = sums(PRED.float(), Y.float())
    assert float(num) == pytest.approx(0 * 1 + 0.3 * 0.01 + 1 * 0.0625, rel=1e-6) and float(den) == 3.0
    assert loss_sums(lambda p, y: (p - y).abs().mean()) is None  # not from make_loss: no sums form

"""The height-shift augmentation (issue 24 study option, off by default): directions and shifts."""

from __future__ import annotations

import pytest
import torch

from bilateral_il.errors import UserError
from bilateral_il.training.augment import height_shift_directions, shift_windows


def test_directions_point_at_the_neighbouring_heights_means_and_mirror_at_the_ends() -> None:
    # three clusters of windows: 19 mm at θ2 = -1, 45 mm at 0, 70 mm at +2 (channel 0), channel 1 flat
    values = torch.tensor([[-1.0, 5.0], [-1.0, 5.0], [0.0, 5.0], [2.0, 5.0], [2.0, 5.0]])
    heights = [19.0, 19.0, 45.0, 70.0, 70.0]
    up, down = height_shift_directions(values, heights)
    assert up[:, 0].tolist() == [1.0, 1.0, 2.0, 2.0, 2.0]  # 19 → 45: +1; 45 → 70: +2; 70: mirrored +2
    assert down[:, 0].tolist() == [-1.0, -1.0, -1.0, -2.0, -2.0]  # 19: mirrored -1; 45 → 19: -1; 70 → 45: -2
    assert up[:, 1].abs().max() == 0 and down[:, 1].abs().max() == 0  # a channel alike at every height


def test_a_window_moves_as_a_whole_inputs_and_targets_alike_at_most_the_fraction_of_the_gap() -> None:
    g = torch.Generator().manual_seed(0)
    n, h, k = 400, 4, 10
    x, y = torch.randn(n, h, 3), torch.randn(n, k, 5)
    up_x, down_x = torch.full((n, 3), 2.0), torch.full((n, 3), -1.0)
    up_y, down_y = torch.full((n, 5), 2.0), torch.full((n, 5), -1.0)
    x2, y2 = shift_windows(x, y, up_x, down_x, up_y, down_y, 0.5, g)
    dx, dy = x2 - x, y2 - y
    assert torch.allclose(dx, dx[:, :1].expand_as(dx), atol=1e-5)
    assert torch.allclose(dy, dy[:, :1, :1].expand_as(dy), atol=1e-5)
    assert torch.allclose(
        dx[:, 0, 0], dy[:, 0, 0], atol=1e-5
    )  # the same constant for the history and the chunk
    assert dx.max() <= 0.5 * 2.0 + 1e-6 and dx.min() >= -0.5 * 1.0 - 1e-6  # up to half of each gap
    assert (dx[:, 0, 0] > 0.5).any() and (dx[:, 0, 0] < -0.25).any()  # both ways, most of the range
    again = shift_windows(x, y, up_x, down_x, up_y, down_y, 0.5, torch.Generator().manual_seed(0))
    assert torch.equal(again[0], x2) and torch.equal(again[1], y2)  # seeded


def test_one_height_is_refused_in_one_line() -> None:
    with pytest.raises(UserError, match="two or more paper heights"):
        height_shift_directions(torch.zeros(3, 2), [45.0, 45.0, 45.0])


def test_both_trainers_train_with_it_and_leave_the_default_untouched(tmp_path) -> None:
    from bilateral_il.training import TrainConfig, fit
    from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act
    from bilateral_il.training.synthetic import synthetic_episodes

    eps = synthetic_episodes(6, 3.0, heights_mm=(19.0, 45.0, 70.0))
    tiny = {"seed": 0, "epochs": 2, "progress": False}
    a = fit(TrainConfig(model="s2sm", autoregression=2, hidden_size=4, **tiny), eps, tmp_path / "a")
    b = fit(TrainConfig(model="s2sm", autoregression=2, hidden_size=4, height_shift=0.5, **tiny),
            eps, tmp_path / "b")  # fmt: skip
    assert a.best_val_loss != b.best_val_loss  # the shift changes what is trained on
    c = fit_act(
        ACTTrainConfig(steps_per_epoch=3, batch_size=16, height_shift=0.5, **tiny), eps, tmp_path / "c"
    )
    assert c.epochs == 2 and torch.isfinite(torch.tensor(c.best_val_loss))

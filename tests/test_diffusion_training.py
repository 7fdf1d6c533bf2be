"""diffusion/training.py: the training loop is its bare step plus data plumbing, nothing more (issue 22,
item 1: benchmarks/diffusion_train.py times the two side by side)."""

import copy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from drip_lite import diffusion as D
from drip_lite.diffusion import training

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_diffusion import fake_sac, synthetic_data  # noqa: E402


@pytest.mark.parametrize("method", ["drip_il", "drip_rl", "dp"])
def test_the_loop_logs_what_the_bare_step_computes_on_the_same_batch(method, monkeypatch):
    data, sac = synthetic_data(n=40), fake_sac()
    captured = {}
    step = training._train_step

    def capture(
        model, opt, b, gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain, **kw
    ):
        if not captured:  # the first step: everything it depends on, before it changes anything
            captured.update(
                model=copy.deepcopy(model),
                b=b,
                gen=gen.get_state(),
                nets=[copy.deepcopy(x) for x in (critic, critic_target)],
                rest=(config, alpha_bars, prior, chain),
            )
        return step(
            model, opt, b, gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain, **kw
        )

    monkeypatch.setattr(training, "_train_step", capture)
    cfg = D.DiffusionConfig(max_steps=2, batch_size=8, hidden=32)
    res = D.train(method, data, cfg, sac=None if method == "dp" else sac, seed=4, progress=False)

    model = captured["model"]
    config, alpha_bars, prior, chain = captured["rest"]
    critic, critic_target = captured["nets"]
    opt = torch.optim.AdamW(model.parameters(), lr=config.head_lr)  # the step's loss precedes its update
    critic_opt = None  # fresh, as train's is at its first step: Adam's first update needs no history
    if critic is not None:
        critic_opt = torch.optim.AdamW(
            critic.parameters(), lr=config.critic_lr, weight_decay=config.weight_decay
        )
    gen = torch.Generator().set_state(captured["gen"])
    bare = step(
        model, opt, captured["b"], gen, config, alpha_bars, critic, critic_target, critic_opt, prior, chain
    )
    assert set(bare) == {"loss_dp"} | (
        {"loss_q", "loss_critic", "q_mean"} if D.METHODS[method].offline_rl else set()
    )
    for key, value in bare.items():
        assert res.history[key][0] == pytest.approx(value, rel=1e-6), key
    assert np.isfinite(res.history["loss_dp"]).all()

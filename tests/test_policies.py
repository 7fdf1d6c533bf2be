"""The policy registry: each name and each checkpoint kind maps to its policy class, and what is neither is
refused with the choices."""

from pathlib import Path

import pytest

from drip_lite.checkpoints import save_checkpoint
from drip_lite.diffusion import DiffusionPolicy
from drip_lite.planners import HybridAStarPolicy, SearchPolicy
from drip_lite.policies import BUILTIN_POLICIES, load_checkpoint_policy, load_policy
from drip_lite.policy import ExpansionOnlyPolicy, RandomPolicy
from drip_lite.ppo import PPOPolicy
from drip_lite.sac import SACPolicy

CHECKPOINTS = Path(__file__).resolve().parent.parent / "data" / "checkpoints"


@pytest.mark.parametrize(
    ("file", "cls", "name"),
    [
        ("sac.pt", SACPolicy, "sac"),
        ("ppo.pt", PPOPolicy, "ppo"),
        ("drip_il.pt", DiffusionPolicy, "drip_il"),
        ("dql.pt", DiffusionPolicy, "dql"),
    ],
)
def test_a_checkpoint_loads_as_the_policy_of_its_kind(file, cls, name):
    policy = load_policy(str(CHECKPOINTS / file))
    assert type(policy) is cls  # exactly: a PPO file must not come back as its SAC parent class
    assert policy.name == name


def test_each_builtin_name_loads_its_policy_and_the_hybrid_astar_budgets_differ():
    classes = {name: type(load_policy(name)) for name in BUILTIN_POLICIES}
    assert classes == {
        "random": RandomPolicy,
        "expansion_only": ExpansionOnlyPolicy,
        "search": SearchPolicy,
        "hybrid_astar": HybridAStarPolicy,
        "hybrid_astar_generous": HybridAStarPolicy,
    }
    assert load_policy("hybrid_astar").budget != load_policy("hybrid_astar_generous").budget


def test_options_reach_the_policy_and_a_reference_row_refuses_them():
    assert load_policy(str(CHECKPOINTS / "sac.pt"), mode="prior").mode == "prior"
    assert load_policy(str(CHECKPOINTS / "drip_il.pt"), k_ratio=0.4).n_network_evals == 10
    with pytest.raises(ValueError, match="takes no options"):
        load_policy("random", mode="prior")


def test_a_name_that_is_no_policy_and_no_file_is_refused_with_the_choices(tmp_path):
    with pytest.raises(FileNotFoundError, match="hybrid_astar_generous"):
        load_policy("hybird_astar")
    with pytest.raises(FileNotFoundError, match="neither a built-in policy"):
        load_policy(str(tmp_path / "missing.pt"))


def test_a_checkpoint_of_an_unknown_kind_is_refused_with_the_kinds_known(tmp_path):
    path = tmp_path / "mystery.pt"
    save_checkpoint(path, "mystery", {"config": {}})
    with pytest.raises(ValueError, match="'mystery'.*expected a diffusion method"):
        load_checkpoint_policy(path)

"""Mutation testing of the code the tables rest on (issue 27, item 2), with mutmut 3.

    python tools/mutation.py                         # every target
    python tools/mutation.py nets sac_update         # some targets
    python tools/mutation.py env_reward_success --survivors  # after new tests: the survivors again
    python tools/mutation.py --table                 # the score table of the stored runs

Slow (minutes per target on 2 cores), so not part of ``make test``; run it under ``nice -n 10``. Needs the
``mutation`` extra (``pip install -e ".[mutation]"``).

Each target is (source file, the functions mutated, the tests that judge them). A target runs in its own
scratch copy ``build/mutation/<target>/`` (the package, the tests and a pyproject.toml whose [tool.mutmut]
names that target's file and tests), so mutmut's ``mutants/`` folder never lands in the checkout and each
target's test selection stays small: mutmut maps every mutated function to the selected tests that call
it, and runs only those per mutant. The score per module (killed / mutants, and killed / non-equivalent
mutants after the equivalents in EQUIVALENT) is printed by ``--table``; docs/mutation.md holds the runs'
tables and explains every survivor.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / "build" / "mutation"
REPORT = ROOT / "docs" / "mutation.md"


@dataclass(frozen=True)
class Target:
    source: str
    """file of drip_lite mutated"""
    functions: tuple[str, ...]
    """mutmut's mangled names of the functions mutated (fnmatch patterns): x_f for a function,
    xǁClassǁmethod for a method"""
    tests: tuple[str, ...]
    """pytest node ids (or files) that judge the mutants"""


T_NETS = (
    "tests/test_nets.py",
    "tests/test_sac.py::test_squashed_moments_match_monte_carlo_of_the_tanh_gaussian",
    "tests/test_sac.py::test_lidar_near_field_channel_is_exp_of_the_body_clearance_and_off_by_default",
)
T_SAC = (
    "tests/test_sac.py::test_one_sac_update_matches_the_td_target_actor_alpha_and_polyak_steps_by_hand",
    "tests/test_sac.py::test_a_terminal_transition_targets_its_reward_alone",
    "tests/test_sac.py::test_log_alpha_is_floored_at_min_log_alpha",
    "tests/test_sac.py::test_discounted_returns_restart_at_every_episode_end",
    "tests/test_sac.py::test_replay_buffer_wraps_around_and_samples_only_stored_rows",
    "tests/test_sac.py::test_env_step_stores_the_terminal_observation_done_only_for_real_ends_and_exact_returns",
    "tests/test_sac.py::test_the_decaying_bc_term_adds_minus_w_log_pi_of_the_demonstration_rows_to_the_actor_loss",
    "tests/test_sac.py::test_the_alpha_loss_gradient_is_minus_the_mean_of_log_pi_plus_the_target_entropy",
)
T_PPO = (
    "tests/test_ppo.py::test_one_ppo_update_matches_the_clipped_surrogate_and_clipped_value_loss_by_hand",
    "tests/test_ppo.py::test_without_value_clipping_the_value_loss_is_half_the_mean_squared_error",
    "tests/test_ppo.py::test_anneal_lr_decays_linearly_to_zero_over_the_budget",
    "tests/test_ppo.py::test_gae_matches_a_case_worked_by_hand",
    "tests/test_ppo.py::test_gae_with_lambda_one_is_the_bootstrapped_discounted_return",
    "tests/test_ppo.py::test_a_ppo_step_follows_the_gradient_of_clip_minus_entropy_plus_value_loss",
    "tests/test_ppo.py::test_minibatches_split_a_shuffled_rollout_and_every_epoch_takes_each_one_step",
    "tests/test_ppo.py::test_target_kl_stops_the_epochs_of_an_update_early",
    "tests/test_ppo.py::test_an_update_reads_a_uint8_bev_with_the_bev_encoder_and_a_constant_return_explains_nothing",
    "tests/test_ppo.py::test_gae_accumulates_in_float64_whatever_the_rollouts_dtype",
)
T_DQL = (
    "tests/test_diffusion.py::test_critic_step_regresses_on_the_td_target_of_the_policys_chain_and_polyak_averages",
    "tests/test_diffusion.py::test_critic_step_clips_the_gradients_global_norm_at_max_grad_norm",
    "tests/test_diffusion.py::test_q_value_term_is_minus_lambda_min_q_over_its_mean_magnitude_at_the_chains_end",
    "tests/test_diffusion.py::test_q_terms_gradient_reaches_eps_theta_through_every_step_of_the_chain",
)
T_ENV = (
    "tests/test_env.py::test_success_rule_holds_at_each_tolerance_and_fails_just_past_it",
    "tests/test_env.py::test_reward_is_time_penalty_plus_normalised_progress_plus_new_best_overlap_plus_the_terminal_bonus",
    "tests/test_env.py::test_a_collision_and_an_exit_from_the_map_pay_their_own_terminal_rewards",
    "tests/test_env.py::test_success_needs_the_whole_car_inside_the_slot",
    "tests/test_env.py::test_standing_still_times_out_after_max_steps",
    "tests/test_env.py::test_out_of_range_action_is_clipped",
    "tests/test_env.py::test_non_finite_action_is_refused_with_a_message",
    "tests/test_env.py::test_step_collision_is_checked_along_the_arc_not_only_at_its_end",
    "tests/test_env.py::test_pose_based_checks_match_footprint_based_ones",
    "tests/test_env.py::test_an_expansion_that_parks_pays_every_chunk_the_whole_progress_and_overlap_and_the_bonus",
    "tests/test_env.py::test_expansion_episode_reports_info",
    "tests/test_env.py::test_pose_distance_is_the_axle_distance_plus_heading_weight_times_the_wrapped_heading_error",
    "tests/test_env.py::test_overlap_is_the_share_of_body_samples_inside_the_goal_footprint_edges_included",
    "tests/test_env.py::test_a_non_finite_action_is_refused_naming_its_first_four_bad_rows_and_the_expected_range",
    "tests/test_env.py::test_a_float32_action_drives_exactly_like_the_same_float64_action",
    "tests/test_env.py::test_with_the_obstacle_window_on_one_row_collides_and_its_neighbour_drives_on",
    "tests/test_env.py::test_gear_shifts_count_reversals_of_the_driving_direction_across_standing_still",
    "tests/test_env.py::test_a_stepped_cores_state_loads_into_a_fresh_core_which_then_steps_identically",
    "tests/test_env.py::test_a_car_parked_by_the_pose_rule_is_not_driven_on_by_the_expansion",
)
T_EVAL = (
    "tests/test_evaluate.py::test_bootstrap_ci_matches_the_normal_approximation_on_a_large_sample",
    "tests/test_evaluate.py::test_bootstrap_ci_of_a_constant_is_that_constant_and_empty_is_nan",
    "tests/test_evaluate.py::test_trajectory_metrics_avg_and_avg_best_on_hand_made_results",
    "tests/test_evaluate.py::test_summarize_ci_is_a_percentile_bootstrap_over_scenes_by_brute_force",
    "tests/test_evaluate.py::test_summarize_ci_widens_with_the_trials_of_a_scene_that_agree_with_each_other",
    "tests/test_evaluate.py::test_summarize_terminations_by_kind_and_by_level_on_hand_made_results",
    "tests/test_evaluate.py::test_per_scene_success_divides_by_each_scenes_own_trials_and_keeps_scenes_without_episodes",
    "tests/test_evaluate.py::test_trajectory_metrics_of_runs_that_never_parked_are_nan",
    "tests/test_evaluate.py::test_bootstrap_ci_defaults_to_2000_draws_from_seed_0_and_the_central_95_percent",
    "tests/test_evaluate.py::test_summarize_ci_is_drawn_from_the_documents_seed_and_nothing_else",
)
T_REPORT = tuple(
    f"tests/test_report.py::{name}"
    for name in (
        "test_pooled_success_is_the_mean_over_seeds_and_scenes_with_a_ci_around_it",
        "test_seed_disagreement_widens_the_interval",
        "test_paired_difference_sees_a_consistent_gain_and_calls_noise_no_difference",
        "test_documents_of_other_scene_sets_are_refused",
        "test_pooled_success_matches_a_brute_force_two_level_bootstrap",
        "test_paired_difference_matches_a_brute_force_paired_bootstrap",
        "test_paired_difference_of_a_constant_gain_is_that_gain_with_a_zero_width_interval",
        "test_pooled_success_of_an_empty_level_is_nan",
        "test_pooled_metric_averages_seeds_and_skips_runs_with_nothing_parked",
        "test_table3_rows_hold_the_pooled_metrics_and_the_delta_to_the_rl_prior",
        "test_table2_rows_hold_the_pooled_cells_and_the_papers_numbers",
        "test_claims_rows_hold_the_paired_difference_and_the_verdict",
        "test_the_tables_bootstraps_draw_2000_replicates_from_seed_0_by_default",
    )
)

TARGETS: dict[str, Target] = {
    "nets": Target("drip_lite/nets.py", ("x_*", "xǁ*"), T_NETS),
    "evaluate": Target(
        "drip_lite/evaluate.py",
        ("x_bootstrap_ci", "x_trajectory_metrics", "x_summarize"),
        T_EVAL,
    ),
    # per_scene_success moved with run_episodes to episodes.py (the layering): the same tests judge it
    "episodes": Target("drip_lite/episodes.py", ("x_per_scene_success", "x_success_rates"), T_EVAL),
    "report": Target(
        "drip_lite/report.py",
        (
            "x__matrix",
            "x_pooled_success",
            "x_paired_difference",
            "x_verdict",
            "x_pooled_metric",
            "x__pct",
            "x__cell",
            "x_success_row",
            "x_table2",
            "x_table3",
            "x_claims",
        ),
        T_REPORT,
    ),
    "sac_update": Target(
        "drip_lite/sac.py",
        ("xǁSACTrainerǁupdate", "x_discounted_returns", "xǁReplayBufferǁadd", "xǁReplayBufferǁsample"),
        T_SAC,
    ),
    "ppo_update": Target("drip_lite/ppo.py", ("xǁPPOTrainerǁupdate", "x_gae"), T_PPO),
    # diffusion.py became a package: the critic step lives in training.py, the value term in losses.py
    "dql_critic": Target("drip_lite/diffusion/training.py", ("x__critic_step",), T_DQL),
    "dql_value_term": Target("drip_lite/diffusion/losses.py", ("x_q_value_term",), T_DQL),
    "env_reward_success": Target(
        "drip_lite/env.py", ("xǁParkingCoreǁstep", "xǁParkingCoreǁ_distance", "xǁParkingCoreǁ_overlap"), T_ENV
    ),
}


def _toml_list(items) -> str:
    return "[" + ", ".join(json.dumps(x) for x in items) + "]"


def prepare(name: str, target: Target, reuse: bool = False) -> Path:
    """build/mutation/<name>/: drip_lite, tests and a pyproject.toml with this target's [tool.mutmut]. With
    ``reuse`` an earlier run's mutants are kept (mutmut regenerates only a changed source file) and the
    tests are refreshed: a rerun after new tests costs the mutants' test runs only."""
    work = WORK / name
    if work.exists() and not reuse:
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    for folder in ("drip_lite", "tests"):
        if (work / folder).exists():
            shutil.rmtree(work / folder)
        shutil.copytree(ROOT / folder, work / folder, ignore=shutil.ignore_patterns("__pycache__"))
    base = (ROOT / "pyproject.toml").read_text()
    base = base.split("[tool.pytest.ini_options]")[0]  # the suite's addopts (-ra) and testpaths stay out
    cfg = (
        "\n[tool.mutmut]\n"
        'source_paths = ["drip_lite/"]\n'
        f"only_mutate = {_toml_list([target.source])}\n"
        f"pytest_add_cli_args_test_selection = {_toml_list(target.tests)}\n"
        'pytest_add_cli_args = ["-q", "-p", "no:cacheprovider", "-x"]\n'
        "timeout_multiplier = 5.0\n"
        "use_git_change_detection = false\n"
    )
    (work / "pyproject.toml").write_text(base + cfg)
    return work


def run_target(
    name: str, target: Target, max_children: int, reuse: bool = False, survivors: bool = False
) -> None:
    """mutmut over ``target``; its statuses go to build/mutation/<name>.json. With ``survivors`` (implies
    ``reuse``) only the mutants the stored run left alive and not listed in EQUIVALENT are tested again and
    the other verdicts are kept: for a rerun after tests were added (none weakened), where a killed mutant
    stays killed. mutmut itself would test every mutant of a function again once a test file that covers it
    changed."""
    module = target.source[:-3].replace("/", ".")
    patterns = [f"{module}.{f}__mutmut_*" for f in target.functions]
    previous: dict[str, str] = {}
    if survivors:
        reuse = True
        previous = json.loads((WORK / f"{name}.json").read_text())
        (WORK / f"{name}.previous.json").write_text(json.dumps(previous, indent=1, ensure_ascii=False))
        patterns = [k for k, v in previous.items() if CATEGORY.get(v) != "killed" and k not in EQUIVALENT]
        if not patterns:
            print(f"[{name}] no survivors to test again", flush=True)
            return
    work = prepare(name, target, reuse)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # mutants/ must win the import
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children), *patterns]
    print(f"[{name}] {' '.join(cmd)}  (in {work})", flush=True)
    log = (WORK / f"{name}.log").open("a" if reuse else "w")
    subprocess.run(cmd, cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, check=False)
    statuses = collect(work, module, target.functions)
    if survivors:  # the verdicts of the mutants not tested again are the stored run's
        statuses = {k: statuses.get(k, v) if k in patterns else v for k, v in previous.items()}
    (WORK / f"{name}.json").write_text(json.dumps(statuses, indent=1, ensure_ascii=False))
    counts = {s: list(statuses.values()).count(s) for s in sorted(set(statuses.values()))}
    print(f"[{name}] {counts}", flush=True)


def collect(work: Path, module: str, functions) -> dict[str, str]:
    """mutant name -> status ("killed", "survived", "timeout", "no tests", ...) from mutmut's results."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [sys.executable, "-m", "mutmut", "results", "--all", "true"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    ).stdout
    import fnmatch

    statuses = {}
    for line in out.splitlines():
        m = re.match(r"\s*(\S+__mutmut_\d+): (.+)$", line)
        if m and any(fnmatch.fnmatch(m.group(1), f"{module}.{f}__mutmut_*") for f in functions):
            statuses[m.group(1)] = m.group(2).strip()
    return statuses


def diff_of(name: str, mutant: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [sys.executable, "-m", "mutmut", "show", mutant],
        cwd=WORK / name,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    ).stdout


_CPU = "device None / left out: tensors land on the default device, the CPU every run here uses"
_2D = "dim +1 instead of -1 on the (N, F) tensors this code only ever sees"
_NUMPY_KERNEL = (
    "the overlap's numpy program runs instead of the numba loop: the two give the same shares"
    " (test_overlap_is_the_share_of_body_samples_inside_the_goal_footprint_edges_included checks both against"
    " shapely)"
)
_DEFAULT_KERNEL = (
    "the collision kernel left out: the default is the config's default, 'numba', and the two kernels give"
    " the same answers (test_numba_and_numpy_geometry_kernels_give_identical_episodes)"
)
_GAE_ZEROS = (
    "the starting advantage 0 in the dtype of last_value: 0 times anything is 0, and the first step's delta"
    " (a float64 one, built on the float64 last_value) makes it float64"
)
_GAE_LAST_VALUE = (
    "last_value kept in its own dtype (float32 from the value net): the last step's delta is then rounded to"
    " float32 once, as every other step's delta is (rewards, values and dones are float32 rollouts), and"
    " collect stores the advantages and returns as float32: a change below float32 resolution"
)
EQUIVALENT: dict[str, str] = {
    # nets.py
    "drip_lite.nets.x_obs_to_tensor__mutmut_5": _CPU,
    "drip_lite.nets.x_obs_to_tensor__mutmut_8": _CPU,
    "drip_lite.nets.xǁObservationEncoderǁ__init____mutmut_41": "feats = instead of +=: feats is 0 before"
    " the BEV branch, the first one added",
    "drip_lite.nets.xǁObservationEncoderǁ__init____mutmut_49": "a probe batch of 2 instead of 1: only"
    " shape[1] is read",
    "drip_lite.nets.xǁObservationEncoderǁ__init____mutmut_72": "persistent=None is falsy like False",
    "drip_lite.nets.xǁObservationEncoderǁlidar_features__mutmut_20": _2D,
    "drip_lite.nets.xǁObservationEncoderǁforward__mutmut_37": _2D,
    "drip_lite.nets.xǁObservationEncoderǁforward__mutmut_4": _CPU,
    "drip_lite.nets.xǁObservationEncoderǁforward__mutmut_6": _CPU,
    "drip_lite.nets.xǁGaussianActorHeadǁforward__mutmut_8": _2D,
    "drip_lite.nets.xǁTwinCriticǁforward__mutmut_6": _2D,
    "drip_lite.nets.xǁTwinCriticǁforward__mutmut_10": "squeeze(+1) of an (N, 1) tensor is squeeze(-1)",
    "drip_lite.nets.xǁTwinCriticǁforward__mutmut_14": "squeeze(+1) of an (N, 1) tensor is squeeze(-1)",
    "drip_lite.nets.x_squashed_moments__mutmut_28": _CPU,
    "drip_lite.nets.x_squashed_moments__mutmut_31": _CPU,
    "drip_lite.nets.x_squashed_moments__mutmut_3": "m - s x instead of m + s x: the 32 Gauss-Hermite nodes"
    " are symmetric about 0 with symmetric weights, so the quadrature sums are the same",
    "drip_lite.nets.x_squashed_moments__mutmut_41": "m - s x instead of m + s x: the 32 Gauss-Hermite nodes"
    " are symmetric about 0 with symmetric weights, so the quadrature sums are the same",
    "drip_lite.nets.x_squashed_moments__mutmut_35": _CPU,
    "drip_lite.nets.x_squashed_moments__mutmut_38": _CPU,
    # sac.py
    "drip_lite.sac.xǁReplayBufferǁsample__mutmut_5": "rng.integers(size) draws from [0, size) like"
    " rng.integers(0, size)",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_6": _CPU,
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_12": _CPU,
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_15": _CPU,
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_11": "mc dtype None: the buffer and the demonstrations store"
    " mc as float32 already",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_14": "mc dtype left out: the buffer and the demonstrations"
    " store mc as float32 already",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_87": "w_bc >= 0: at w_bc = 0 the branch adds 0 * a finite"
    " log-density (actions clamped to +-0.97)",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_118": "zip strict=None over two equally long parameter lists",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_121": "zip without strict, equally long lists",
    "drip_lite.sac.xǁSACTrainerǁupdate__mutmut_122": "zip strict=False over two equally long parameter lists",
    # ppo.py
    "drip_lite.ppo.x_gae__mutmut_8": "np.zeros_like(None) is a 0-d float64 zero that broadcasts like the (N,)"
    " one",
    "drip_lite.ppo.x_gae__mutmut_9": _GAE_ZEROS,
    "drip_lite.ppo.x_gae__mutmut_11": _GAE_ZEROS,
    "drip_lite.ppo.x_gae__mutmut_14": _GAE_LAST_VALUE,
    "drip_lite.ppo.x_gae__mutmut_16": _GAE_LAST_VALUE,
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_19": _CPU,
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_22": _CPU,
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_26": "approx_kl's start value is overwritten by the first"
    " minibatch",
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_61": "|r - 1| >= eps instead of >: differs only on an exact"
    " float tie",
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_68": "std - 1e-8 instead of + 1e-8: a relative change of"
    " 2e-8 / std, below float32 resolution",
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_134": "KL >= target instead of >: differs only on an exact"
    " float tie",
    "drip_lite.ppo.xǁPPOTrainerǁupdate__mutmut_158": 'float("NAN") is nan like float("nan")',
    # report.py
    "drip_lite.report.x__matrix__mutmut_36": "per_scene without dtype: the documents hold floats (ints would"
    " give the same means)",
    "drip_lite.report.x__matrix__mutmut_38": "per_scene without dtype: the documents hold floats (ints would"
    " give the same means)",
    "drip_lite.report.x_pooled_success__mutmut_16": 'float("NAN") is nan like float("nan")',
    "drip_lite.report.x_pooled_success__mutmut_24": "rng.integers(S, ...) draws from [0, S) with the same"
    " stream as rng.integers(0, S, ...)",
    "drip_lite.report.x_pooled_success__mutmut_34": "rng.integers(S, ...) draws from [0, S) with the same"
    " stream as rng.integers(0, S, ...)",
    "drip_lite.report.x_pooled_success__mutmut_44": "zip strict=None over two n_boot-long arrays",
    "drip_lite.report.x_pooled_success__mutmut_47": "zip without strict over two n_boot-long arrays",
    "drip_lite.report.x_pooled_success__mutmut_48": "zip strict=False over two n_boot-long arrays",
    "drip_lite.report.x_pooled_metric__mutmut_22": "np.mean([]) is nan too (with a warning)",
    "drip_lite.report.x_pooled_metric__mutmut_27": 'float("NAN") is nan like float("nan")',
    # evaluate.py
    "drip_lite.evaluate.x_bootstrap_ci__mutmut_24": "rng.integers(S, ...) draws from [0, S) with the same"
    " stream as rng.integers(0, S, ...)",
    "drip_lite.episodes.x_per_scene_success__mutmut_10": "astype(None) is float64 like astype(float)",
    "drip_lite.episodes.x_success_rates__mutmut_24": "the mean of a level without scenes is nan too (with a"
    " warning)",
    "drip_lite.episodes.x_success_rates__mutmut_28": 'float("NAN") is nan like float("nan")',
    "drip_lite.evaluate.x_bootstrap_ci__mutmut_6": "no dtype: int or float means are equal",
    "drip_lite.evaluate.x_bootstrap_ci__mutmut_8": "no dtype: int or float means are equal",
    "drip_lite.evaluate.x_bootstrap_ci__mutmut_13": 'float("NAN") is nan like float("nan")',
    "drip_lite.evaluate.x_bootstrap_ci__mutmut_16": 'float("NAN") is nan like float("nan")',
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_22": 'float("NAN") is nan like float("nan")',
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_13": "metrics without a dtype: the means and minima of"
    " int or float arrays are the same floats",
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_15": "metrics without a dtype: the means and minima of"
    " int or float arrays are the same floats",
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_18": "the mean of no successes is nan too (with a"
    " warning)",
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_37": "np.mean([]) is nan too (with a warning)",
    "drip_lite.evaluate.x_trajectory_metrics__mutmut_42": 'float("NAN") is nan like float("nan")',
    "drip_lite.evaluate.x_summarize__mutmut_24": "the mean of an empty level is nan too (with a warning)",
    "drip_lite.evaluate.x_summarize__mutmut_28": 'float("NAN") is nan like float("nan")',
    # diffusion/training.py
    "drip_lite.diffusion.training.x__critic_step__mutmut_7": 'mu2 = sigma2 = "": a noise-started chain'
    " never reads them",
    "drip_lite.diffusion.training.x__critic_step__mutmut_22": _CPU,
    "drip_lite.diffusion.training.x__critic_step__mutmut_26": _CPU,
    "drip_lite.diffusion.training.x__critic_step__mutmut_108": "zip strict=None over two equally long"
    " parameter lists",
    "drip_lite.diffusion.training.x__critic_step__mutmut_111": "zip without strict, equally long lists",
    "drip_lite.diffusion.training.x__critic_step__mutmut_112": "zip strict=False, equally long lists",
    # env.py
    "drip_lite.env.xǁParkingCoreǁ_overlap__mutmut_2": _NUMPY_KERNEL,
    "drip_lite.env.xǁParkingCoreǁ_overlap__mutmut_3": _NUMPY_KERNEL,
    "drip_lite.env.xǁParkingCoreǁ_overlap__mutmut_4": _NUMPY_KERNEL,
    **{
        f"drip_lite.env.xǁParkingCoreǁ_overlap__mutmut_{k}": "[:, 2:4] instead of [:, 2:3] of the (N, 3)"
        " poses is the same heading column"
        for k in (55, 58, 78, 81)
    },
    "drip_lite.env.xǁParkingCoreǁ_overlap__mutmut_109": "mean(axis=+1) of the (N, 21) inside-answers is"
    " mean(axis=-1)",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_58": "the map-edge test's kernel None instead of the config's:"
    " None is not 'numba', so the numpy program runs, which gives the same answers"
    " (test_numba_and_numpy_geometry_kernels_give_identical_episodes)",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_62": _DEFAULT_KERNEL,
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_70": _DEFAULT_KERNEL,
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_170": "all(axis=+1) over the (K, 4) corners-in-slot answers"
    " is all(axis=-1)",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_175": "steps_used as float64 ones: the step counts it holds"
    " (1 plus the expansion's chunks) are small integers, exact in float64, and only the reward reads it",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_177": "steps_used without a dtype: float64 ones, as for"
    " step__mutmut_175",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_182": "the expansion tried at steps == max_steps too: its"
    " budget is then 0 chunks, which no path of positive length fits (a car on its goal has already parked"
    " by the pose rule), so it finds nothing",
    "drip_lite.env.xǁParkingCoreǁstep__mutmut_103": "|step| >= 1e-9 instead of > as the moving threshold:"
    " differs only on a step of exactly 1e-9 m",
}
"""mutant name -> why it cannot change behaviour here (docs/mutation.md lists them)"""

CATEGORY = {"killed": "killed", "timeout": "killed"}  # mutmut counts a timeout as caught


def write_report(names) -> str:
    """docs/mutation.md: per target the mutants, killed (timeouts included, as mutmut counts them), explained
    equivalent ones, and the score killed / (mutants - equivalent); then every surviving mutant."""
    rows, survivors = [], []
    for name in names:
        f = WORK / f"{name}.json"
        if not f.exists():
            rows.append(f"| {name} | {TARGETS[name].source} | not run | | | | |")
            continue
        statuses = json.loads(f.read_text())
        total = len(statuses)
        killed = sum(CATEGORY.get(v) == "killed" for v in statuses.values())
        timeouts = sum(v == "timeout" for v in statuses.values())
        equivalent = [k for k, v in statuses.items() if CATEGORY.get(v) != "killed" and k in EQUIVALENT]
        alive = [k for k, v in statuses.items() if CATEGORY.get(v) != "killed" and k not in EQUIVALENT]
        score = killed / max(total - len(equivalent), 1)
        rows.append(
            f"| {name} | {TARGETS[name].source} | {total} | {killed} ({timeouts} timeouts) "
            f"| {len(equivalent)} | {len(alive)} | {100 * score:.1f} % |"
        )
        for k in alive:
            survivors.append(f"- `{k}` ({statuses[k]})")
    table = "\n".join(
        [
            "| target | file | mutants | killed | equivalent | surviving | score (killed / non-equivalent) |",
            "|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    return table + "\n\nSurviving non-equivalent mutants:\n\n" + ("\n".join(survivors) or "none") + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("targets", nargs="*", help=f"some of {', '.join(TARGETS)} (default: all)")
    ap.add_argument("--max-children", type=int, default=2, help="parallel mutants (default 2: the 2 cores)")
    ap.add_argument("--show-survivors", action="store_true", help="print the diff of every surviving mutant")
    ap.add_argument("--table", action="store_true", help="print the score table of the stored runs and stop")
    ap.add_argument(
        "--reuse", action="store_true", help="keep an earlier run's mutants; rerun with the new tests"
    )
    ap.add_argument(
        "--survivors",
        action="store_true",
        help="with the stored run's mutants, test again only its non-equivalent survivors, keep the rest",
    )
    args = ap.parse_args(argv)
    names = args.targets or list(TARGETS)
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        ap.error(f"unknown targets {unknown}; expected some of {', '.join(TARGETS)}")
    if args.table:
        print(write_report(names))
        return 0
    for name in names:
        run_target(name, TARGETS[name], args.max_children, args.reuse, args.survivors)
        if args.show_survivors:
            statuses = json.loads((WORK / f"{name}.json").read_text())
            for mutant, status in statuses.items():
                if status != "killed":
                    print(f"# {mutant}: {status}\n{diff_of(name, mutant)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

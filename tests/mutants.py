"""Planted-bug checks: plant plausible bugs one at a time in a copy of the tree and run the
tests that should catch each (``make mutants``; not a test module).

Every entry of :data:`MUTANTS` names a source file, an exact snippet of it, the bug to put in its
place, the tests to run and what the bug is. The script copies the working tree (uncommitted
edits included) to a temporary folder, checks that the unmutated tests pass there, then for
each mutant replaces the snippet (it must occur exactly once: a snippet that is gone or
ambiguous is an error, so the list cannot rot silently when code moves), runs the tests with a
time limit, and restores the file. A mutant is *killed* when the tests fail (or time out),
*survived* when they pass. The table goes to stdout; the exit code is 1 when any mutant
survived or any snippet was not found, 0 when every one was killed.

    python tests/mutants.py                 # all mutants
    python tests/mutants.py -k iql -k cql   # those whose id contains 'iql' or 'cql'
    python tests/mutants.py --list          # the list, nothing run
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str  # relative to the repository root
    original: str | tuple[str, ...]  # exact snippet(s), each must occur exactly once
    mutated: str | tuple[str, ...]  # what each snippet becomes

    def edits(self) -> list[tuple[str, str]]:
        o, m = self.original, self.mutated
        return list(zip(o, m)) if isinstance(o, tuple) else [(o, m)]
    tests: tuple[str, ...]  # pytest node ids or files, relative to the repository root
    what: str


M = Mutant
T_ACQ = "tests/test_acquisition.py"
T_FUSED = "tests/test_rl_fused.py"
T_TEACH = "tests/test_teachers.py"
T_FIT = ("tests/test_fit_reward.py::test_bt_loss_matches_hand_computation",
         "tests/test_fit_reward.py::test_labels_to_pairs_targets_skip_and_padding",
         "tests/test_fit_reward.py::test_labels_outside_the_dataset_are_rejected",
         "tests/test_fit_reward.py::test_label_snippet_bounds_are_exact",
         "tests/test_fit_reward.py::test_heldout_accuracy_rises_with_labels")
T_POOL = "tests/test_pool.py"
T_TARGETS = "tests/test_rl_targets.py"


def targets(name: str, *extra: str) -> tuple[str, ...]:
    """test_rl_targets.py's hand-computed target test and masking test of algorithm ``name``."""
    first = {"iql": "test_iql_target_value_loss_and_masking",
             "cql": "test_cql_target_takes_the_smaller_critic_at_the_next_state",
             "bcq": "test_soft_clipped_double_q_target[bcq]",
             "bear": "test_soft_clipped_double_q_target[bear]"}[name]
    return (f"{T_TARGETS}::{first}",
            f"{T_TARGETS}::test_terminal_rows_ignore_their_next_state_and_others_use_it[{name}]",
            *(f"{T_TARGETS}::{e}" for e in extra))


T_AWR_W = (f"{T_TARGETS}::test_awr_advantage_weights_hand_example",)
T_TDL = ("tests/test_rl_common.py::test_td_lambda_scan_matches_the_backward_loop",
         "tests/test_rl_common.py::test_td_lambda_known_values",
         "tests/test_rl_targets.py::test_awr_returns_mask_terminals_and_bootstrap_timeouts")
T_LEARN = "tests/test_rl_learn.py"
T_SCORES = ("tests/test_rl_common.py::test_summary_scores",)
T_SUCCESS = ("tests/test_eval.py::test_rollout_success_and_task_rewards",)
T_DEG = ("tests/test_rl_common.py::test_degradation_formula_matches_the_papers_table",)
T_QUERY = "tests/test_query_cli.py"

MUTANTS: list[Mutant] = [
    # ---- acquisition scores --------------------------------------------------------------
    M("acq-dis-fraction", "oprl_cli/reward/acquisition.py",
      "            p = _votes(a, rt[pr[:, 1]], 1)\n            out[s:s + chunk] = p * (1.0 - p)",
      "            p = _votes(a, rt[pr[:, 1]], 1)\n            out[s:s + chunk] = p",
      (T_ACQ,), "pair disagreement scores the vote fraction p, not p (1 - p)"),
    M("acq-dis-ties", "oprl_cli/reward/acquisition.py",
      "+ 0.5 * np.count_nonzero(a == b, axis=axis)) / n",
      "+ 0.0 * np.count_nonzero(a == b, axis=axis)) / n",
      (T_ACQ,), "a tied vote counts as B, not half"),
    M("acq-info-entropy-only", "oprl_cli/reward/acquisition.py",
      "return np.maximum(binary_entropy(p.mean(axis=axis)) - h.mean(axis=axis), 0.0)",
      "return np.maximum(binary_entropy(p.mean(axis=axis)), 0.0)",
      (T_ACQ,), "information gain without the expected-entropy term (max entropy)"),
    M("acq-info-beta-ignored", "oprl_cli/reward/acquisition.py",
      "            if b != 1:\n                a *= b",
      "            if b != 1:\n                a *= 1",
      (T_ACQ,), "score_pairs ignores the Bradley-Terry temperature beta"),
    M("acq-bt-sign", "oprl_cli/reward/acquisition.py",
      "    return 0.5 * (1.0 + np.tanh(0.5 * x))",
      "    return 0.5 * (1.0 - np.tanh(0.5 * x))",
      (T_ACQ,), "bt_probs gives P(B better)"),
    M("acq-snippet-return-off-by-one", "oprl_cli/reward/acquisition.py",
      "return (c[:, pos + int(length)] - c[:, pos]).astype(np.float32)",
      "return (c[:, pos + int(length) - 1] - c[:, pos]).astype(np.float32)",
      (T_ACQ,), "posterior snippet returns drop the snippet's last state"),
    M("select-worst-first", "oprl_cli/reward/select.py",
      "    order = np.lexsort((-tie, -scores))\n    order = order[valid[order]]",
      "    order = np.lexsort((-tie, scores))\n    order = order[valid[order]]",
      (T_ACQ,), "query selection takes the lowest-scoring pairs"),
    # ---- teacher knobs ---------------------------------------------------------------------
    M("teach-myopic-reversed", "oprl_cli/reward/teachers.py",
      "w = np.float64(gamma) ** np.arange(int(length) - 1, -1, -1, dtype=np.float64)",
      "w = np.float64(gamma) ** np.arange(int(length), dtype=np.float64)",
      (T_TEACH,), "myopic discount weighs the first steps most, not the last"),
    M("teach-beta-ignored", "oprl_cli/reward/teachers.py",
      "p_a = 0.5 * (1.0 + np.tanh(0.5 * cfg.beta * d))",
      "p_a = 0.5 * (1.0 + np.tanh(0.5 * d))",
      (T_TEACH,), "Boltzmann teacher ignores its rationality beta"),
    M("teach-mistake-halved", "oprl_cli/reward/teachers.py",
      "flip = (u_flip < cfg.mistake) & (lab != LABEL_EQUAL)",
      "flip = (u_flip < 0.5 * cfg.mistake) & (lab != LABEL_EQUAL)",
      (T_TEACH,), "mistake probability applied at half its value"),
    M("teach-skip-either", "oprl_cli/reward/teachers.py",
      "lab[np.maximum(ra, rb) < cfg.skip_below] = LABEL_SKIP",
      "lab[np.minimum(ra, rb) < cfg.skip_below] = LABEL_SKIP",
      (T_TEACH,), "skips when either snippet (not both) is below the threshold"),
    M("teach-equal-signed", "oprl_cli/reward/teachers.py",
      "lab[np.abs(ra - rb) < cfg.equal_within] = LABEL_EQUAL",
      "lab[(ra - rb) < cfg.equal_within] = LABEL_EQUAL",
      (T_TEACH,), "'equal' threshold on the signed, not absolute, difference"),
    # ---- Bradley-Terry loss and its targets ------------------------------------------------
    M("bt-loss-sign", "oprl_cli/reward/fit.py",
      "    logits = ret_a - ret_b\n",
      "    logits = ret_b - ret_a\n",
      T_FIT, "Bradley-Terry logit R_B - R_A (learns the reverse preference)"),
    M("bt-equal-target", "oprl_cli/reward/fit.py",
      "target = np.where(lab == LABEL_A, 1.0, np.where(lab == LABEL_B, 0.0, 0.5))",
      "target = np.where(lab == LABEL_A, 1.0, np.where(lab == LABEL_B, 0.0, 1.0))",
      T_FIT, "an 'equal' answer trains as 'A better'"),
    # ---- snippet bounds --------------------------------------------------------------------
    M("pool-offset-past-end", "oprl_cli/reward/pool.py",
      "    offs = rng.integers(0, slack + 1)",
      "    offs = rng.integers(0, slack + 2)",
      (T_POOL,), "a snippet's random offset can push it one step past its episode's end"),
    M("pool-chunks-round-up", "oprl_cli/reward/pool.py",
      "    n_chunks = lens // length",
      "    n_chunks = -(-lens // length)",
      (T_POOL,), "episodes shorter than a snippet still give one (snippets cross episode ends)"),
    M("fit-labels-past-end", "oprl_cli/reward/fit.py",
      "        out = (s < 0) | (s + ln > T)",
      "        out = (s < 0) | (s + ln > T + 1)",
      T_FIT, "a labelled snippet may run one row past the dataset's end"),
    M("teach-bounds-past-end", "oprl_cli/reward/teachers.py",
      "if (np.maximum(start_a, start_b) + length).max() > len(ds) or \\",
      "if (np.maximum(start_a, start_b) + length).max() > len(ds) + 1 or \\",
      (T_TEACH,), "the teacher accepts a snippet one row past the dataset's end"),
    # ---- Q-learning: TD targets and episode-end masking ----------------------------------
    M("buffer-timeout-is-terminal", "oprl_cli/rl/data.py",
      "self.done = torch.from_numpy(ds.terminals[rows].astype(np.float32))",
      "self.done = torch.from_numpy((ds.terminals | ds.timeouts)[rows].astype(np.float32))",
      (f"{T_TARGETS}::test_replay_buffer_bootstraps_through_timeouts",),
      "time-limit truncations stop bootstrapping like terminals"),
    M("iql-no-mask", "oprl_cli/rl/iql.py",
      "target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * next_v",
      "target = c.reward_scale * batch.rew + c.discount * next_v",
      targets("iql"), "IQL bootstraps through terminal transitions"),
    M("iql-no-discount", "oprl_cli/rl/iql.py",
      "target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * next_v",
      "target = c.reward_scale * batch.rew + (1.0 - batch.done) * next_v",
      targets("iql"), "IQL's TD target is undiscounted"),
    M("iql-v-of-s", "oprl_cli/rl/iql.py",
      "next_v = self.v(batch.next_obs).squeeze(-1)",
      "next_v = self.v(batch.obs).squeeze(-1)",
      targets("iql"), "IQL bootstraps from V(s), not V(s')"),
    M("iql-expectile-swapped", "oprl_cli/rl/iql.py",
      "w = torch.where(diff > 0, expectile, 1.0 - expectile)",
      "w = torch.where(diff > 0, 1.0 - expectile, expectile)",
      (*targets("iql"), f"{T_LEARN}::test_iql_discrete_chain_q_ordering"),
      "IQL's expectile weights swapped (a lower, not upper, expectile)"),
    M("cql-no-mask", "oprl_cli/rl/cql.py",
      "target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * tq",
      "target = c.reward_scale * batch.rew + c.discount * tq",
      targets("cql"), "CQL bootstraps through terminal transitions"),
    M("cql-no-discount", "oprl_cli/rl/cql.py",
      "target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * tq",
      "target = c.reward_scale * batch.rew + (1.0 - batch.done) * tq",
      targets("cql"), "CQL's TD target is undiscounted"),
    M("cql-max-critic", "oprl_cli/rl/cql.py",
      "tq = self.q_target(torch.cat([batch.next_obs, next_a], -1)).squeeze(-1).min(0).values",
      "tq = self.q_target(torch.cat([batch.next_obs, next_a], -1)).squeeze(-1).max(0).values",
      targets("cql"), "CQL's target takes the larger, not the smaller, twin critic"),
    M("cql-q-of-s", "oprl_cli/rl/cql.py",
      "tq = self.q_target(torch.cat([batch.next_obs, next_a], -1)).squeeze(-1).min(0).values",
      "tq = self.q_target(torch.cat([batch.obs, next_a], -1)).squeeze(-1).min(0).values",
      targets("cql"), "CQL bootstraps from Q(s, a'), not Q(s', a')"),
    M("bcq-no-mask", "oprl_cli/rl/bcq.py",
      "target = batch.rew + c.discount * (1.0 - batch.done) * tq",
      "target = batch.rew + c.discount * tq",
      targets("bcq"), "BCQ bootstraps through terminal transitions"),
    M("bcq-no-discount", "oprl_cli/rl/bcq.py",
      "target = batch.rew + c.discount * (1.0 - batch.done) * tq",
      "target = batch.rew + (1.0 - batch.done) * tq",
      targets("bcq"), "BCQ's TD target is undiscounted"),
    M("bcq-q-of-s", "oprl_cli/rl/bcq.py",
      "nxt = batch.next_obs.repeat_interleave(c.n_samples, 0)",
      "nxt = batch.obs.repeat_interleave(c.n_samples, 0)",
      targets("bcq"), "BCQ bootstraps from the current, not the next, state"),
    M("bcq-soft-clip-swapped", "oprl_cli/rl/bcq.py",
      "return lmbda * q_next.min(0).values + (1.0 - lmbda) * q_next.max(0).values",
      "return lmbda * q_next.max(0).values + (1.0 - lmbda) * q_next.min(0).values",
      targets("bcq", "test_soft_clipped_double_q_target[bear]"),
      "BCQ/BEAR soft clipped double-Q weighs the max with lambda"),
    M("bear-no-mask", "oprl_cli/rl/bear.py",
      "return rew + discount * (1.0 - done) * soft_clipped_target(q_next, lmbda).max(0).values",
      "return rew + discount * soft_clipped_target(q_next, lmbda).max(0).values",
      targets("bear", "test_bear_critic_target_hand_example"),
      "BEAR bootstraps through terminal transitions"),
    M("bear-no-discount", "oprl_cli/rl/bear.py",
      "return rew + discount * (1.0 - done) * soft_clipped_target(q_next, lmbda).max(0).values",
      "return rew + (1.0 - done) * soft_clipped_target(q_next, lmbda).max(0).values",
      targets("bear", "test_bear_critic_target_hand_example"), "BEAR's TD target is undiscounted"),
    M("bear-mean-over-samples", "oprl_cli/rl/bear.py",
      "return rew + discount * (1.0 - done) * soft_clipped_target(q_next, lmbda).max(0).values",
      "return rew + discount * (1.0 - done) * soft_clipped_target(q_next, lmbda).mean(0)",
      targets("bear", "test_bear_critic_target_hand_example"),
      "BEAR averages, not maximises, over the sampled next actions"),
    M("bear-q-of-s", "oprl_cli/rl/bear.py",
      "q_in = torch.cat([batch.next_obs.unsqueeze(0).expand(K, B, -1), nxt], -1)",
      "q_in = torch.cat([batch.obs.unsqueeze(0).expand(K, B, -1), nxt], -1)",
      targets("bear", "test_bear_critic_target_hand_example"),
      "BEAR bootstraps from the current, not the next, state"),
    # ---- AWR -------------------------------------------------------------------------------
    M("awr-adv-sign", "oprl_cli/rl/awr.py",
      "        adv = g - v\n",
      "        adv = v - g\n",
      (f"{T_LEARN}::test_awr_bandit_moves_to_the_best_action",
       f"{T_LEARN}::test_awr_discrete_chain_values_and_actions"),
      "AWR advantage V - G (weights the worst actions)"),
    M("awr-temperature-inverted", "oprl_cli/rl/awr.py",
      "return np.minimum(np.exp(np.minimum(a / temperature, 50.0)), clip).astype(np.float32)",
      "return np.minimum(np.exp(np.minimum(a * temperature, 50.0)), clip).astype(np.float32)",
      (*T_AWR_W, f"{T_LEARN}::test_awr_bandit_moves_to_the_best_action"),
      "AWR weights exp(A * temperature)"),
    M("awr-no-clip", "oprl_cli/rl/awr.py",
      "return np.minimum(np.exp(np.minimum(a / temperature, 50.0)), clip).astype(np.float32)",
      "return np.exp(np.minimum(a / temperature, 50.0)).astype(np.float32)",
      T_AWR_W, "AWR weights not clipped"),
    M("awr-adv-not-centred", "oprl_cli/rl/awr.py",
      "        a = (a - a.mean()) / (a.std() + 1e-5)",
      "        a = a / (a.std() + 1e-5)",
      T_AWR_W, "AWR advantages scaled but not centred"),
    M("tdl-no-terminal-mask", "oprl_cli/rl/data.py",
      "    boot = np.where(term, 0.0, v)\n",
      "    boot = v\n",
      T_TDL, "TD(lambda) bootstraps through terminal transitions"),
    M("tdl-lambda-swapped", "oprl_cli/rl/data.py",
      "b = np.where(ends, r + discount * boot, r + discount * (1.0 - lam) * v)",
      "b = np.where(ends, r + discount * boot, r + discount * lam * v)",
      T_TDL, "TD(lambda) weighs the one-step value by lambda, not 1 - lambda"),
    M("awr-critic-scale", "oprl_cli/rl/awr.py",
      "return 0.5 * (target * (1.0 - discount) - v_norm).pow(2).mean()",
      "return 0.5 * (target - v_norm).pow(2).mean()",
      (f"{T_TARGETS}::test_awr_critic_loss_is_in_units_of_one_over_one_minus_discount",
       f"{T_LEARN}::test_awr_discrete_chain_values_and_actions"),
      "AWR critic regresses normalised values on unnormalised returns"),
    # ---- evaluation normalisations -----------------------------------------------------
    M("eval-d4rl-no-min", "oprl_cli/rl/evaluate.py",
      "return 100.0 * (np.asarray(ret, np.float64) - ref_min) / (ref_max - ref_min)",
      "return 100.0 * np.asarray(ret, np.float64) / (ref_max - ref_min)",
      T_SCORES, "D4RL score does not subtract the reference minimum"),
    M("eval-paper-score-gt", "oprl_cli/rl/evaluate.py",
      "return 100.0 * (np.asarray(ret, np.float64) - random_return) / (gt_return - random_return)",
      "return 100.0 * (np.asarray(ret, np.float64) - random_return) / gt_return",
      T_SCORES, "paper score divides by the GT return, not GT - random"),
    M("eval-success-at-reset-only", "oprl_cli/rl/evaluate.py",
      "                    if goal_a is not None and np.linalg.norm(o2[:2] - goal_a) <= "
      "success_radius:\n                        success[i] = True\n",
      "",
      T_SUCCESS, "success only counted when the episode starts at the goal"),
    M("eval-success-radius", "oprl_cli/rl/evaluate.py",
      "np.linalg.norm(o2[:2] - goal_a) <= success_radius",
      "np.linalg.norm(o2[:2] - goal_a) <= 2 * success_radius",
      T_SUCCESS, "maze success radius doubled"),
    # ---- the command line ------------------------------------------------------------------
    M("cli-sigpipe-traceback", "oprl_cli/cli/__init__.py",
      ("        signal.signal(signal.SIGPIPE, signal.SIG_DFL)\n",
       "    except BrokenPipeError:\n        try:\n            sys.stdout = None"),
      ("        pass\n",
       "    except ZeroDivisionError:\n        try:\n            sys.stdout = None"),
      ("tests/test_cli_basics.py::test_sigpipe_is_quiet",),
      "a closed output pipe is not handled (BrokenPipeError or an error line)"),
    # ---- the compiled step loop (oprl_cli/fused_steps.c; the library rebuilds) --------------
    M("fused-relu-mask", "oprl_cli/fused_steps.c",
      "            for (int64_t j = 0; j < n; j++)\n                if (!(h[j] > 0.0f)) gi[j] = 0.0f;",
      "            (void)h;",
      (T_FUSED,), "the backward pass does not apply the ReLU's mask"),
    M("fused-momentum-ignored", "oprl_cli/fused_steps.c",
      "stacked_grads(L, d, B, k, W, mW, mb, hs, gs, momentum);",
      "stacked_grads(L, d, B, k, W, mW, mb, hs, gs, 0.0f);",
      (T_FUSED,), "SGD forgets the weights' momentum (buf = grad)"),
    M("fused-bias-grad", "oprl_cli/fused_steps.c",
      "gb[c] = beta == 0.0f ? 0.0f : gb[c] * beta;\n        for (int r = 0; r < B; r++) {\n            const float *row = g + (int64_t)r * dout;\n            for (int c = 0; c < dout; c++) gb[c] += row[c];",
      "gb[c] = beta == 0.0f ? 0.0f : gb[c] * beta;\n        for (int r = 0; r < B; r++) {\n            const float *row = g + (int64_t)r * dout;\n            for (int c = 0; c < dout; c++) gb[c] += row[c] * (r == 0);",
      (T_FUSED,), "the bias gradient sums only the batch's first row"),
    M("fused-narrow-transpose", "oprl_cli/fused_steps.c",
      "for (int i = 0; i < din; i++) Wt[c * din + i] = W[(int64_t)i * dout + c];",
      "for (int i = 0; i < din; i++) Wt[c * din + i] = W[((int64_t)c * din + i) % ((int64_t)din * dout)];",
      (T_FUSED,), "a narrow layer reads its weights untransposed"),
    M("fused-bound-penalty", "oprl_cli/fused_steps.c",
      "                            gq += viol * vscale;",
      "                            (void)vscale;",
      (T_FUSED,), "the actor's bound penalty has no gradient"),
    M("fused-softmax-onehot", "oprl_cli/fused_steps.c",
      "        gr[ai] -= ws;\n",
      "\n",
      (T_FUSED,), "the discrete actor's gradient misses the chosen action's -1"),
    M("fused-adam-bias-correction", "oprl_cli/fused_steps.c",
      "const float step_size = (float)(lr / bc1)",
      "const float step_size = (float)(lr)",
      (T_FUSED,), "Adam without its first-moment bias correction"),
    # ---- degradation % -------------------------------------------------------------------
    M("deg-random-ignored", "oprl_cli/rl/degradation.py",
      "    lo = min(avg, zero, rand)\n",
      "    lo = min(avg, zero)\n",
      T_DEG, "degradation % leaves the random policy out of the denominator"),
    M("deg-abs-gt", "oprl_cli/rl/degradation.py",
      "return max(gt - max(avg, zero, rand), 0.0) / (gt - lo) * 100.0",
      "return max(gt - max(avg, zero, rand), 0.0) / abs(gt) * 100.0",
      T_DEG, "degradation % divides by |GT| (the BCQ/BEAR/CQL tables' variant)"),
    M("deg-mean-of-others", "oprl_cli/rl/degradation.py",
      "return max(gt - max(avg, zero, rand), 0.0) / (gt - lo) * 100.0",
      "return max(gt - (avg + zero + rand) / 3, 0.0) / (gt - lo) * 100.0",
      T_DEG, "degradation % against the mean, not the best, of the trivial rewards"),
]


# ---- runner ---------------------------------------------------------------------------------

IGNORE = shutil.ignore_patterns(".venv", ".git", "__pycache__", ".pytest_cache", "*.egg-info",
                                "demo-out", "*.pyc")


def copy_tree(dst: Path) -> Path:
    tree = dst / "tree"
    shutil.copytree(ROOT, tree, ignore=IGNORE, symlinks=True)
    return tree


def pytest_cmd(tests) -> list[str]:
    return [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
            "-o", "addopts=", *tests]


def run_tests(tree: Path, tests, timeout: float) -> tuple[str, float, str]:
    env = dict(os.environ, PYTHONPATH=str(tree), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               PYTHONDONTWRITEBYTECODE="1",
               # a mutant of the compiled step loop builds its own library: keep it with the tree
               OPRL_CACHE_DIR=str(tree / ".oprl-cache"))
    t0 = time.perf_counter()
    try:
        p = subprocess.run(pytest_cmd(tests), cwd=tree, env=env, capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0, ""
    tail = (p.stdout + p.stderr).strip().splitlines()[-1:] or [""]
    return ("pass" if p.returncode == 0 else "fail"), time.perf_counter() - t0, tail[0]


def locate(tree: Path, m: Mutant) -> tuple[Path, str]:
    path = tree / m.file
    if not path.exists():
        raise LookupError(f"{m.id}: {m.file} does not exist")
    text = path.read_text()
    for orig, _ in m.edits():
        n = text.count(orig)
        if n != 1:
            raise LookupError(f"{m.id}: original snippet found {n} times in {m.file} "
                              "(code moved? update tests/mutants.py)")
    return path, text


def mutate(text: str, m: Mutant) -> str:
    for orig, new in m.edits():
        text = text.replace(orig, new)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", action="append", default=[], help="run mutants whose id contains this")
    ap.add_argument("--list", action="store_true", help="print the list and exit")
    ap.add_argument("--timeout", type=float, default=600, help="seconds per mutant's tests")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip checking that the unmutated tests pass")
    a = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not a.k or any(k in m.id for k in a.k)]
    if a.list:
        for m in chosen:
            print(f"{m.id:30s} {m.file:32s} {m.what}")
        return 0
    if not chosen:
        print("no mutant matches", file=sys.stderr)
        return 2
    import signal

    def stop(signum, frame):  # clean the temporary copy up on `kill` too
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    with tempfile.TemporaryDirectory(prefix="oprl-mutants-") as tmp:
        tree = copy_tree(Path(tmp))
        # every snippet must be found before anything runs
        missing = []
        for m in chosen:
            try:
                locate(tree, m)
            except LookupError as e:
                missing.append(str(e))
        for e in missing:
            print(f"ERROR {e}", file=sys.stderr)
        probe = subprocess.run([sys.executable, "-c", "import oprl_cli; print(oprl_cli.__file__)"],
                               cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)),
                               capture_output=True, text=True)
        if not probe.stdout.strip().startswith(str(tree)):
            print(f"ERROR the copy's oprl_cli is not the one imported: {probe.stdout}"
                  f"{probe.stderr}", file=sys.stderr)
            return 2
        chosen = [m for m in chosen if not any(e.startswith(m.id + ":") for e in missing)]
        if not a.no_baseline:
            tests = sorted({t for m in chosen for t in m.tests})
            st, dt, tail = run_tests(tree, tests, a.timeout * 3)
            print(f"baseline (unmutated, {len(tests)} test targets): {st} in {dt:.0f} s",
                  file=sys.stderr)
            if st != "pass":
                print(f"ERROR the unmutated tests do not pass: {tail}", file=sys.stderr)
                return 2
        rows = []
        for i, m in enumerate(chosen, 1):
            path, text = locate(tree, m)
            path.write_text(mutate(text, m))
            try:
                st, dt, tail = run_tests(tree, m.tests, a.timeout)
            finally:
                path.write_text(text)
            verdict = "SURVIVED" if st == "pass" else ("killed (timeout)" if st == "timeout"
                                                      else "killed")
            rows.append((m, verdict, dt))
            print(f"[{i}/{len(chosen)}] {m.id}: {verdict} ({dt:.0f} s)", file=sys.stderr)
        killed = sum(v.startswith("killed") for _, v, _ in rows)
        print(f"{'mutant':30s} {'verdict':17s} {'s':>5s}  what")
        for m, v, dt in rows:
            print(f"{m.id:30s} {v:17s} {dt:5.0f}  {m.what}")
        total = len(rows) + len(missing)
        print(f"killed {killed} of {total} ({100.0 * killed / max(total, 1):.0f}%)"
              + (f"; {len(missing)} snippet(s) not found" if missing else ""))
        return 0 if killed == total else 1


if __name__ == "__main__":
    sys.exit(main())

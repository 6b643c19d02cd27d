"""Worked examples of every command, stored once: ``--help`` shows them as the command's
epilog and the man pages' EXAMPLES sections are generated from them
(:mod:`oprl_cli.cli.manpage`). Each example is ``(what it does, command line)``; the files
named are the ones the lines before make, as in ``examples/demo.sh``."""

from __future__ import annotations

EXAMPLES: dict[str, list[tuple[str, str]]] = {
    "collect": [
        ("A D4RL-equivalent maze2d-umaze dataset (1M steps), made locally",
         "oprl collect maze2d-umaze -o umaze"),
        ("A small one for trying things out", "oprl collect maze2d-umaze --steps 60000 "
         "--seed 0 -o umaze-small"),
        ("Random-policy HalfCheetah data", "oprl collect halfcheetah-random -o cheetah"),
    ],
    "info": [
        ("What a file holds (the table goes to stderr)", "oprl info umaze.labels.h5"),
        ("The same as JSON on stdout", "oprl info umaze.reward.h5 --json"),
        ("What the data itself shows of a task: steps of 200 with the pole turning clockwise",
         "oprl info cartpole --task cartpole-windmill-cw"),
    ],
    "pool": [
        ("Candidate snippets and pairs, plus held-out pairs", "oprl pool umaze -o pool.h5"),
        ("Fewer, longer snippets", "oprl pool umaze --snippets 400 --length 100 -o pool.h5"),
    ],
    "query": [
        ("The first round: random pairs (no model to score with yet)",
         "oprl query pool.h5 --acq random -n 5 -o q0.h5"),
        ("Later rounds: the pair the ensemble disagrees on most, skipping labelled ones",
         "oprl query pool.h5 --model reward.h5 --labels labels.h5 --acq ensem-dis -n 1 "
         "-o q1.h5"),
    ],
    "label": [
        ("A simulated teacher answers from the dataset's rewards",
         "oprl label q0.h5 --oracle -o labels.h5"),
        ("A noisy teacher (B-Pref): Boltzmann rationality 1, 10% mistakes",
         "oprl label q0.h5 --oracle --beta 1 --mistake 0.1 -o labels.h5"),
        ("A person answers at the terminal, watching GIFs of each pair",
         "oprl label q0.h5 --interactive -o labels.h5"),
    ],
    "fit-reward": [
        ("Fit the paper's 7-member ensemble (held-out accuracy from the labels' pool)",
         "oprl fit-reward labels.h5 -o reward.h5"),
        ("One more epoch after new labels, warm-started from the last model",
         "oprl fit-reward labels.h5 --init reward.h5 --epochs 1 -o reward-1.h5"),
        ("The whole round as a pipeline",
         "oprl pool umaze | oprl query --acq random -n 5 | oprl label --oracle | "
         "oprl fit-reward"),
    ],
    "learn-reward": [
        ("The paper's active loop in one process: 10 rounds of ensemble disagreement",
         "oprl learn-reward umaze --acq ensem-dis --rounds 10 -o umaze.reward.h5"),
    ],
    "render": [
        ("A side-by-side GIF (and a PNG summary) of each queried pair",
         "oprl render q1.h5 -o gifs --png"),
    ],
    "reward-map": [
        ("The learned reward beside the true one, a policy's rollouts drawn on both",
         "oprl reward-map medium --model reward.h5 --task medium-constrained --policy "
         "policy.h5 --episodes 3 -o map.png"),
        ("The true task reward alone, each point scored at velocity 0",
         "oprl reward-map open --task orbit-ccw --velocity zero -o orbit.png"),
    ],
    "relabel": [
        ("Replace the rewards by the learnt model's",
         "oprl relabel umaze --reward reward.h5 -o umaze-learned"),
        ("The paper's degenerate rewards", "oprl relabel umaze --reward zero -o umaze-zero"),
    ],
    "train-policy": [
        ("AWR offline on the relabelled dataset",
         "oprl train-policy umaze-learned --algo awr -o policy.h5"),
        ("IQL for 50,000 steps with other hidden layers",
         "oprl train-policy umaze-learned --algo iql --steps 50000 --hidden 128,128 "
         "-o iql.h5"),
    ],
    "eval": [
        ("Roll a policy out in the dataset's evaluation env, 3 seeds",
         "oprl eval policy.h5 --episodes 10 --seeds 0,1,2 -o eval.h5"),
        ("A uniform random policy in the same env (the paper's score 0)",
         "oprl eval policy.h5 --uniform-random -o random.h5"),
    ],
    "degradation": [
        ("Is a zero or average reward already enough on this dataset?",
         "oprl degradation umaze --algo awr --seeds 3"),
        ("The same trainings as Ray tasks on an existing cluster",
         "oprl degradation umaze --seeds 3 --executor ray --ray-address auto"),
        ("Follow the nine trainings side by side in TensorBoard while they run "
         "(`tensorboard --logdir runs`)", "oprl degradation umaze --tensorboard runs"),
    ],
    "table": [
        ("The paper's tables (markdown, JSON, CSV) and learning curves from a results folder",
         "oprl table examples-out/oprl_table -o tables"),
        ("Degradation results of several datasets and algorithms in one table",
         "oprl table umaze.degradation.json medium.degradation.json -o tables --no-plots"),
    ],
    "export": [
        ("A dataset as a flat D4RL-style HDF5 file for code written for D4RL",
         "oprl export umaze --format d4rl -o umaze.hdf5"),
    ],
    "labels": [
        ("Uni-RLHF's crowdsourced labels onto the dataset they were made on",
         "oprl labels import hopper_human_labels/ -d hopper.hdf5 -o labels.h5"),
        ("oprl labels in Preference Transformer's layout",
         "oprl labels export labels.h5 --format pt -o human_label/hopper"),
    ],
    "labels import": [
        ("Uni-RLHF's crowdsourced labels (the folder of the three pickles)",
         "oprl labels import hopper_human_labels/ -d hopper.hdf5 -o labels.h5"),
        ("Preference Transformer's labels, 100-step segments (its --query_len)",
         "oprl labels import human_label/hopper -d hopper.hdf5 -L 100 -o labels.h5"),
        ("Then fit a reward to them", "oprl fit-reward labels.h5 -o reward.h5"),
    ],
    "labels export": [
        ("As Uni-RLHF's scripted-label layout", "oprl labels export labels.h5 --format "
         "uni-rlhf-fake -o hopper_fake_labels"),
        ("As an .npz of index arrays", "oprl labels export labels.h5 --format npz -o labels.npz"),
    ],
    "labels merge": [
        ("Five annotators' answers, one label per pair by majority",
         "oprl labels merge crowd.h5 -o merged.h5"),
        ("Leave out annotators below 80 % on the gold pairs; keep every vote",
         "oprl labels merge alice.h5 bob.h5 --rule soft --min-gold-accuracy 0.8 -o soft.h5"),
        ("Then fit a reward to them", "oprl fit-reward merged.h5 -o reward.h5"),
    ],
    "man": [
        ("A command's manual page", "oprl man query"),
        ("Its roff source", "oprl man query --roff > oprl-query.1"),
    ],
}


def epilog(name: str) -> str | None:
    """The ``--help`` epilog of command ``name`` (None when it has no examples)."""
    ex = EXAMPLES.get(name)
    if not ex:
        return None
    lines = ["Examples:", "", "\b"]  # \b: click keeps the block's line breaks
    for what, cmd in ex:
        lines += [f"  # {what}", f"  {cmd}"]
    return "\n".join(lines)


def attach(app) -> None:
    """Give every registered command without an epilog its examples."""
    for ci in app.registered_commands:
        name = ci.name or (ci.callback.__name__.replace("_", "-") if ci.callback else None)
        if name and not ci.epilog:
            ci.epilog = epilog(name)

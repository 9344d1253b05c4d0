"""A probe sweep stopped after its final stage's first chunk (its search stage finished), for `test_sweep`'s test
that a checkpoint of an earlier version resumes: `data/resume-probe.tar.xz` holds its directory as the code of
commit ec15c70 wrote it (before `EnvState` held `EnvParams` and a `resets.Pool`), `data/resume-probe-results.csv`
that code's results of the sweep uninterrupted.  Its runs use the start pool, the reward flip and TD-Ex's
successors in both branch modes, so every field of the env state a sweep saves is in the checkpoint.

Made with the suite's settings (`conftest.py`'s XLA flags and JAX options) by `python tests/resume_probe.py OUT`
(then `tar -cJf tests/data/resume-probe.tar.xz -C OUT sweep`) and `python tests/resume_probe.py OUT full` (its
`results.csv`).
"""

import sys

from discount_jax import envs, experiment as E, runner, sweep

EXPERIMENT = E.Experiment(
    name="resume-probe",
    title="Probe: PPO and TD-Ex, flipped and not, with a start pool",
    tasks=("probe",),
    tiny_tasks=("probe",),
    configs=(
        E.Config.of("PPO", "ppo", gamma_critic=0.9, gamma=0.9, flip_gamma=0.9),
        E.Config.of("TD-Ex", "ppo_td_ex", n_extra=2, gamma_critic=0.9, gamma=0.9, flip_gamma=0.9),
        E.Config.of("TD-Ex ref", "ppo_td_ex", n_extra=2, gamma_critic=0.9, gamma=0.9, flip_gamma=0.9,
                    td_ex_branch="reference"),
    ),
    flips=(False, True),
    metric="episode_discounted_return",
    selection="selection_discounted_return",
)
SCALE = E.Scale(
    total_steps=1024, seeds=1, search_seeds=1, lr_grid=((3e-4, 3.0), (1e-3, 1.0)), rollout_length=128,
    num_envs=2, num_minibatches=4, epochs=2, chunk_iterations=1, env=envs.EnvConfig(start_pool=2),
)  # fmt: skip
STOP_AFTER = ("probe-final", 1)  # chunks of one iteration: the final stage's checkpoint after chunk 1 of 4


if __name__ == "__main__":
    full = sys.argv[2:] == ["full"]
    try:
        sweep.run_sweeps([EXPERIMENT], "tiny", sys.argv[1] + ("/full" if full else "/sweep"), scale=SCALE,
                         progress=False, plot=False, stop_after=None if full else STOP_AFTER)  # fmt: skip
    except runner.SweepInterrupted as stop:
        print(stop)

"""The environment layer: tasks as pure functions, wrapped by the paper's transforms, built from one `EnvConfig`.

- `config.py`: `EnvConfig`, every env setting, validated once;
- `core.py`: `Env` (auto-reset, branching), `EnvState`, `EnvParams` (a run's env parameters), the flip step;
- `transforms.py`: the transforms `Env.transition` folds (action clip, reward flip, time limit, time feature);
- `tasks.py`: the `Task` protocol, Brax's MuJoCo tasks and the probe chain;
- `resets.py`: the reset schemes (masked resets in packed rounds, a start pool);
- `linesearch.py`, `mjx_warp.py`: MJX accelerations (its line search in chunks, MuJoCo Warp);
- `gym_terms.py`: Gym v2's reward terms that Brax's tasks lack or set otherwise (`EnvConfig.reward_terms`);
- `make.py`: `make_env(task, config)`, which picks the task once.
"""

from discount_jax.envs.config import (
    DEFAULT_START_POOL, DEFAULT_TIME_LIMIT, ENV_FIELDS, MJX_IMPLS, EnvConfig, check_action_units, check_clip_actions,
    check_reward_terms, check_start_pool, resolve_start_pool,
)  # fmt: skip
from discount_jax.envs.core import (
    ENV_PARAM_FIELDS, FLIP_RULES, FLIP_THRESHOLD, NO_FLIP, START_SCHEME, Env, EnvParams, EnvState, flip_step,
    flip_step_by_rule, reference_flip_step, resolve_flip_t0,
)  # fmt: skip
from discount_jax.envs.gym_terms import GYM_V2_KWARGS, REWARD_TERMS, GymTerms
from discount_jax.envs.make import make_env
from discount_jax.envs.transforms import TIME_FEATURE_SCALE, Transform, flipped_reward, with_time_feature
from discount_jax.envs.tasks import (
    ACTION_UNITS, BACKENDS, MUJOCO_TASKS, PROBE_TASKS, RESCALED_TASKS, TASKS, BraxTask, ProbeState, ProbeTask,
    Task, brax_action_range, takes_controls_brax_rescales, to_brax_action,
)  # fmt: skip


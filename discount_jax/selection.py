"""The learning-rate search's choice: per configuration, the pair its final stage runs at.

The winner per (configuration, flip) maximises the mean over search seeds of the selection metric at the
search's last iteration (the last 100 training episodes' return, undiscounted in scenario 1 and discounted
in scenario 2); a run that diverged, or whose value is not finite, counts as -inf.
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def choose_learning_rates(search: pd.DataFrame, selection: str) -> pd.DataFrame:
    """Per (config, flip): the (lr_actor, beta) maximising the mean over seeds of the final `selection` value."""
    last = search[search.iteration == search.iteration.max()].copy()
    last["score"] = np.where(last.diverged | ~np.isfinite(last[selection]), -np.inf, last[selection])
    scores = last.groupby(["config", "flip", "lr_actor", "critic_lr_ratio"], sort=False)["score"].mean()
    scores = scores.reset_index()
    best = scores.loc[scores.groupby(["config", "flip"], sort=False)["score"].idxmax()]
    return best.rename(columns={"score": f"search_{selection}"}).reset_index(drop=True)


def chosen_pairs(chosen: pd.DataFrame) -> dict[tuple[str, bool], tuple[float, float]]:
    """`choose_learning_rates`' table as `plan_stage` takes it: (config, flip) -> (lr_actor, beta)."""
    return {(r.config, bool(r.flip)): (r.lr_actor, r.critic_lr_ratio) for r in chosen.itertuples()}

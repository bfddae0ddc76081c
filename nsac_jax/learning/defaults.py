"""Per-environment default settings of ``NSACConfig`` (from our experiments; see README).

``NSACConfig`` applies its env's row when it is built (``ENV_DEFAULTS``); an explicit value wins.
"""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # Every actor step stays within a batch KL of 0.01 to the rollout policy (max_kl: a replacement
    # is kept only within it; max_kl_refit: refits and growth are backtracked into it): seed 102
    # fell from 500 to 289 after one replacement of KL 0.042. 10 seeds x 500k, greedy
    # (benchmarks/robustness.py): seeds 100-109 499.35 (worst 494.4; replacements bounded only:
    # 497.34, worst 473.4; neither: 473.51, worst 289.1), seeds 0-9 499.98 (worst 499.8; 500.00
    # without). MountainCar is unchanged by the replacement bound (-100.82 / -100.00), the rest
    # is not measured with it (Postman-Fixed-v0: its own row below), so it stays a preset.
    "CartPole-v1": {"total_steps": 500_000, "max_kl": 0.01, "max_kl_refit": True},
    # The same bound gets Acrobot's worst seed above -90 on both batches (10 seeds x 1M, greedy):
    # seeds 100-109 -84.34 (worst -87.6; without: -84.42, worst -92.2), seeds 0-9 -83.86 (worst
    # -87.7; without: -81.96, worst -84.4). The replacement bound alone: -84.39 (-88.9) / -84.50
    # (-89.1); both with max_kl 0.02: seeds 0-9 -84.53 (worst -92.8).
    "Acrobot-v1": {"total_steps": 1_000_000, "max_kl": 0.01, "max_kl_refit": True},
    # Sparse reward: without normalised critic inputs (velocity is ~1/20 the scale of position)
    # and an entropy bonus the car never reaches the flag (-200). 10 seeds x 1M steps: gamma 0.99
    # -119.4 (2 seeds never reach it), entropy 0.02 -122.0, 16 envs x 64 steps -111.6,
    # gamma 0.995 -110.5 (1 seed never reaches it): the longer horizon is kept.
    # The count bonus 0.5 / sqrt(n) on a 0.01 grid of (position, velocity) (180 x 14 cells) gets
    # every seed to the flag (benchmarks/robustness.py, 10 seeds x 1M, greedy): seeds 0-9 -100.85
    # (worst -104.5; without it -111.68, worst -200), seeds 100-109 -99.58 (worst -103.9).
    "MountainCar-v0": {"total_steps": 1_000_000, "normalize_critic_obs": True, "entropy_coef": 0.01, "gamma": 0.995,
                       "count_bonus": 0.5, "count_bin": 0.01},
    # 15-minute steps, observations from month numbers to watts: the critic needs normalised inputs.
    # Every episode starts on 1 January, so unstaggered envs share one date and a batch is 32 hours
    # of one season: the 5-zone collapses were winters forgotten (a collapsed seed of the 20-year
    # run, -52,911, spends -10,000 to -12,400 a month from November to March on heat 14/cool 28,
    # and matches the good seed from April to October); stagger_envs puts every season in a batch
    # (5-zone, 3 seeds x 2 years: -10,799 +- 792, no seed below -12,000).
    "HVAC-1Zone-v0": {"total_steps": 20 * 35_040, "normalize_critic_obs": True, "stagger_envs": True},
    # Tried and not kept: actor_exclude = ("heating_setpoint", "cooling_setpoint") (the rules may
    # not test the previous action) gave 10 seeds -16,405 +- 8,041 against -15,572 +- 8,077
    # without; 4 seeds still collapse below -20,000.
    "HVAC-5Zone-v0": {"total_steps": 20 * 35_040, "normalize_critic_obs": True, "stagger_envs": True},
    # Postman-v0: no row. Tried and not kept (2 seeds x 150k, greedy): the count bonus
    # count_bonus = 1 on masked Postman-v0 counted on the letter statuses -197.90 (without: -191.6
    # at 300k); the bonus and conditions of Postman-Fixed-v0's row below, on masked Postman-v0:
    # 2 seeds x 2M -199.79 (Table 1's default cell: -109.90); its KL bound alone on the default
    # config, 2 seeds x 1M, -151.49 (without: -133.39).
    # Postman-Fixed-v0 (its own row; the Q-table's comes from its family Postman-v0): without a
    # bonus no seed ever delivers (-200.00, Table 1). MBIE-EB's count_bonus / sqrt(n(s, a)) on
    # (state, action) pairs rewards a first pickup, which a state count cannot (a pickup on the
    # wrong cell reaches a counted state); 6 conditions let one rule say "at letter i's destination,
    # carrying it"; the KL bound on a reservoir of past states keeps replacements from turning the
    # ensemble over every ~13 updates. Unmasked, 10 seeds x 2M, greedy (README, Postman): -12.05
    # +- 94.00 (8 seeds deliver, 32.02-37.97); without the bound -90.80 +- 124.76 (5 deliver).
    # On the saddle-free refit 10.66 +- 64.14 (9 deliver every letter); entropy_coef 0.01 on top
    # -39.36 +- 110.80 (7 deliver); count_bonus_decay_from 0.75 -14.40 +- 92.86 (7 seeds unchanged,
    # a late deliverer lost); num_rules 24 -78.01 +- 111.64 (5 deliver). What the delivering seeds
    # lose is the route: each runs one fixed tour, no wasted action.
    # The row also sets the masked runs (action_mask = true), Table 1's Postman-Fixed-v0/masked:
    # 37.36 +- 3.50, one seed at 26.92 (without the row: 38.16 +- 0.71, every seed >= 37.04).
    # Tried and not kept (2 seeds, without the bound): count_bonus 1 on states (150k) -200.00;
    # max_conditions 4 without a bonus (100k) -200.00; at 2M, 6 conditions without a bonus
    # -200.00, and with count_actions: count_bonus 5 -200.00, 20 with 3 conditions -200.00, 8
    # conditions 28.52, 24 rules 27.25 and -200.00, kl_coef 2 -200.00 (the row's bonus and 6
    # conditions without the bound: 32.08). The fields go together: a config that zeroes count_bonus must
    # also set count_actions = false, and one that zeroes max_kl trust_states = 0.
    "Postman-Fixed-v0": {"count_bonus": 10.0, "count_actions": True, "max_conditions": 6, "max_kl": 0.01,
                         "max_kl_refit": True, "trust_states": 1024},
}

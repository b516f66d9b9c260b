# @package rewards
# BeyondMimic / OmniXtreme Tab. VII rewards (the defaults of omnixtreme/envs/config.py:RewardsConfig) with adaptive sigmas.
scale_by_dt: true
only_positive: false      # true: clip each step's total reward at 0 (legged_gym); see RewardsConfig
adaptive_std: true        # PBHC's adaptive sigmas, per clip std^2 = min(std^2, running mean error) (envs/adaptive_std.py): on an H100
                          # 8 experts reached 38.8 mm / 96 % in 17 min vs 60.9 mm / 89 % in 18 min with the fixed sigmas
                          # (docs/results/experts.md); false = BeyondMimic's fixed sigmas (all results before 2026-12-22)
adaptive_std_rate: 0.001  # EMA rate per env step of the per-clip mean error the sigmas follow
adaptive_std_min_ratio: 0.1   # an adaptive std never falls below this fraction of its configured std

"""Published numbers to compare against (episode return over 1000 steps, original reward).

Read off the paper's figures by eye (approximate), or quoted from the rl-baselines3-zoo benchmark (v3 envs,
1M env steps, deterministic evaluation).
"""

# method -> {env family: return}
PAPER_RETURNS: dict[str, dict[str, float]] = {
    "PCP (paper, ~64k episodes)": {"Swimmer": 187.0, "HalfCheetah": 3880.0},
    "PCP (paper, 10k episodes)": {"Swimmer": 105.0, "HalfCheetah": 1000.0},
    "ground truth + CEM N=50 (paper)": {"Swimmer": 146.0, "HalfCheetah": 4900.0},
    "PPO (paper, Kostrikov)": {"Swimmer": 118.0, "HalfCheetah": 3500.0},
}
# paper Fig. 4: ground truth + CEM (N=50, K=5, 3 rounds), horizon -> return; HalfCheetah with action noise in planning
PAPER_HORIZON_RETURNS: dict[str, dict[int, float]] = {
    "Swimmer": {10: 33.0, 50: 112.0, 100: 144.0, 150: 165.0, 200: 155.0},
    "HalfCheetah": {20: 4930.0, 30: 8720.0, 40: 10360.0, 50: 3700.0, 100: 1960.0},
}
# env family -> {planner with the exact model: return}, paper section 4 / reference-results
PAPER_PLANNER_CEILINGS: dict[str, dict[str, float]] = {
    "Swimmer": {"ground truth + CEM N=500 (paper)": 193.0},
}
ZOO_RETURNS: dict[str, dict[str, float]] = {
    "PPO (rl-zoo, 1M steps)": {"Swimmer": 281.6, "HalfCheetah": 5819.0},
    "SAC (rl-zoo, 1M steps)": {"Swimmer": 345.6, "HalfCheetah": 9536.0},
}


def env_family(env_id: str) -> str:
    """``"Swimmer-v5"`` -> ``"Swimmer"``."""
    return env_id.split("-")[0]


def reference_lines(env_id: str) -> dict[str, float]:
    """All published returns for an env id, by method."""
    family = env_family(env_id)
    lines = {}
    for table in (PAPER_RETURNS, ZOO_RETURNS):
        lines.update({method: values[family] for method, values in table.items() if family in values})
    return lines

"""rl-zoo3's ``enjoy`` with PCPMPC and PETS registered and this project's hyperparameters:

python -m sb3_mbrl.enjoy --algo pcpmpc --env Swimmer-v5 -f logs/
"""

from sb3_mbrl.zoo import run

if __name__ == "__main__":
    import rl_zoo3.enjoy

    run(rl_zoo3.enjoy.enjoy, project_config=False)

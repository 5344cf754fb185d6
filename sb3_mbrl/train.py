"""rl-zoo3's ``train`` with PCPMPC and PETS registered and this project's hyperparameters:

python -m sb3_mbrl.train --algo pcpmpc --env Swimmer-v5
python -m sb3_mbrl.train --algo pets --env HalfCheetah-v5
python -m sb3_mbrl.train --algo ppo --env Swimmer-v5
"""

from sb3_mbrl.zoo import run

if __name__ == "__main__":
    import rl_zoo3.train

    run(rl_zoo3.train.train)

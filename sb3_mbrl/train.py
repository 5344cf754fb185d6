"""rl-zoo3's ``train`` with PCPMPC and PETS registered and this project's hyperparameters:

python -m sb3_mbrl.train --algo pcpmpc --env Swimmer-v5
python -m sb3_mbrl.train --algo pets --env HalfCheetah-v5
python -m sb3_mbrl.train --algo ppo --env Swimmer-v5

and runs that continue where they stopped: ``--checkpoint-freq N`` keeps one checkpoint every N env steps (model,
dataset or replay buffer, evaluation record), ``--resume`` continues the latest run under ``-f`` from it, up to
``-n`` env steps in all:

python -m sb3_mbrl.train --algo pcpmpc --env Swimmer-v5 -n 1000000 --eval-freq 50000 --checkpoint-freq 50000
python -m sb3_mbrl.train --algo pcpmpc --env Swimmer-v5 -n 1000000 --eval-freq 50000 --checkpoint-freq 50000 --resume
"""

from sb3_mbrl.zoo import run_train

if __name__ == "__main__":
    run_train()

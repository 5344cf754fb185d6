import os

from setuptools import find_packages, setup

with open(os.path.join(os.path.dirname(__file__), "sb3_mbrl", "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

setup(
    name="sb3_mbrl",
    version=__version__,
    description="Model-based RL for Stable-Baselines3: plan-conditional predictors with CEM model-predictive control",
    packages=[*find_packages(exclude=["tests", "benchmarks", "hyperparams"]), "sb3_mbrl.hyperparams"],
    # the rl-zoo3 style hyperparameter files, found as sb3_mbrl.hyperparams whether installed editable or not
    package_dir={"sb3_mbrl.hyperparams": "hyperparams"},
    package_data={"sb3_mbrl": ["version.txt", "py.typed"], "sb3_mbrl.hyperparams": ["*.yml"]},
    python_requires=">=3.10",
    install_requires=[
        "stable-baselines3>=2.3,<3",
        # a range: with torch==2.13.0 (CPU build) already installed nothing more is pulled
        "torch>=2.3",
        "gymnasium[mujoco]>=1.0,<2",
        # 3.16 and newer print a deprecation warning for HalfCheetah's XML (compiler settotalmass)
        "mujoco>=3.2,<3.16",
        "tensorboard>=2.9",
        "tqdm",
        "rich",
        "matplotlib",
        "pandas",
        "rl_zoo3>=2.3,<3",
        # rl_zoo3's enjoy imports it without declaring it
        "requests",
    ],
    extras_require={
        "tests": ["pytest>=7", "pytest-xdist"],
        # --jobs N / --ray-address of compare and the sweeps; optuna (for -optimize) comes with rl_zoo3
        "distributed": ["ray>=2.9"],
        # the documentation site (docs/): python -m sphinx -W -b html docs docs/_build/html
        "docs": ["sphinx>=7", "myst-parser>=2", "sphinx_rtd_theme>=2", "sphinx-copybutton"],
    },
)

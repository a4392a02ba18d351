"""ihac: LLM-guided hierarchical RL experiments (IHAC and its baselines).

Importing the package registers every task with gymnasium as ``ihac/<Task>-v0``, so
``import ihac_cli; gymnasium.make("ihac/KeyInBox-v0")`` works, and so does
``gymnasium.make("ihac_cli:ihac/KeyInBox-v0")`` in a fresh interpreter (gymnasium >= 1.0
has no plugin entry points; its ``module:id`` form imports the module first).
"""

PROGRAM = "ihac"  # the command's name (also the cache folder's and the answer sets' version key)

from .envs import all_tasks as _all_tasks  # noqa: E402

_all_tasks()  # importing the env families registers their gymnasium ids

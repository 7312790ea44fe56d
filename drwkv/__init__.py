"""drwkv: Decision-RWKV on CPUs.

``import drwkv`` loads the C++ WKV kernels (``drwkv.ops``) and, where gymnasium is installed, registers
the D'Claw gymnasium environments (``drwkv/DClawTurnFixed-T0-v1`` ... ``drwkv/DClawTurnRandom-T9-v1``).
A deployment install may leave gymnasium out: ``drwkv.policy`` needs only torch and numpy.
"""
from drwkv import ops  # noqa: F401  (fails with build instructions when the extension is missing)

try:
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:  # deployment without the environments
    _gymnasium = None
if _gymnasium is not None:
    from drwkv_envs.registration import register_envs as _register_envs

    _register_envs()  # gymnasium ids only: string entry points, mujoco is imported on first gym.make

__version__ = "0.1.0"

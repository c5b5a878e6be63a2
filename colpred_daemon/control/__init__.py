"""Neural NMPC (paper Sec. IV): model, collision heads, one OCP, acados / CasADi backends.

Importing this package does not import acados; the acados backend is loaded on demand.
"""
from .config import NMPCConfig
from .controller import ControlCommand, NeuralNMPC
from .heads import (
    BoxObstacle,
    CollisionHead,
    CylinderObstacle,
    NetworkHead,
    ObstacleSetHead,
    SphereHead,
    SphereObstacle,
    obstacle_params,
)

__all__ = [
    "BoxObstacle", "CollisionHead", "ControlCommand", "CylinderObstacle", "NMPCConfig",
    "NetworkHead", "NeuralNMPC", "ObstacleSetHead", "SphereHead", "SphereObstacle",
    "obstacle_params",
]

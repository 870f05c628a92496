"""quadsto-sitl: STO + BSMC quadrotor control, offline and as a MAVLink SITL loop.

The numerics (model, observer, controllers, disturbances, metrics, engine) are free of I/O;
the vehicle process, the offboard daemon and the ground-station tools are thin shells around them.
"""

__version__ = "0.1.0"

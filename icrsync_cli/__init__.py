"""icrsync: steering synchronization for rovers with independently steerable wheels.

The pure core (``kinematics``, ``controllers``, ``estimation``, ``actuators``,
``contact``, ``simulation``, ``model``) works on numpy arrays and frozen dataclasses.
Config loading (``config``), log I/O (``logio``), plotting and the CLI sit on top.
"""

__version__ = "0.1.0"

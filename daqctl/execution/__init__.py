"""Running trajectories on a rig: the executor (open and closed loop), position sources, step-table scans.

This layer sits between the service and the controller: it plays the sequences the planner
(:mod:`daqctl.planner`) compiles through a :class:`~daqctl.control.controller.RigController`, so each
one passes the same interlocks as any sequence.
"""

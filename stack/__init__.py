"""fingergait.stack: the dual-stage finger-gait controller as a library.

Pure computation, no transport: hand model (Pinocchio), grasp quality (Sec. 3), gait
planner (Sec. 4), force optimisation (Sec. 5), solver backends, the MuJoCo plant and the
message types exchanged between plant and controller.
"""

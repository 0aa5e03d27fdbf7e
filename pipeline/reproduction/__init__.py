"""Reproduction: closed-loop execution of a learned skill on the simulated UR5 (issue 7).

    hardware.py    the Robot, Gripper, Camera and cell protocols the executor uses (the PyBullet cell is one)
    ur.py          the real cell behind them: UR5 over ur_rtde, Robotiq 2F socket, RealSense (optional extra)
    observer.py    what the robot sees: camera → perception → poses in the base frame (+ priors, fusion)
    grasp.py       the learned grasp made executable (approach axis, fingertip height, pad clearance)
    motion.py      Cartesian servoing at the control rate (IK per step, joint velocity limits, F/T watch)
    safety.py      10 N force-change collision check, force traces and their plots
    insertion.py   F/T-guided compliant insertion with lead-in chamfers, tooth-phase and spiral search
    executor.py    Algorithm 2 per procedure (+ visual feedback and goal filtering), post-collision reaction
    scenarios.py   general / clutter / interference cases (seeded worlds)
    report.py      execute.json and summary.md
    batch.py       ``cli.py execute``: cases → scoring (pipeline/scoring.py, after the fact) → report
"""

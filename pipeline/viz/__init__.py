"""Looking at the stages' outputs in 3-D: recordings for the rerun viewer, written from the files a stage left.

    python cli.py replay runs/d0/demo --out runs/d0/repr --rerun runs/d0/replay.rrd
    rerun runs/d0/replay.rrd

    rerun_log.py   log_replay (demo + representation [+ skill]) and log_execution (execute's folder) → FILE.rrd
"""

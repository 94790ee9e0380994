"""Prints the PID controller file retuned for an actuation delay (neural_block_control/app/
tune_pid.py; docs/delay.md, "A PID that is fair under delay"):

    .venv/bin/python tools/tune_pid.py --delay 0.0025 > config/controllers/pid_delay.yaml
"""
import sys

from neural_block_control.app.tune_pid import main

if __name__ == "__main__":
    sys.exit(main())

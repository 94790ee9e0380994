"""`python -m neural_block_control` is the `nbc` command."""
from neural_block_control.cli import main

raise SystemExit(main())

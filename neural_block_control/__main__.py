"""`python -m neural_block_control` is the `nbc` command."""
from neural_block_control.app.cli import main

raise SystemExit(main())

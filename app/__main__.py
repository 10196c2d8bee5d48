import sys

from app.lifecycle import early_stop

early_stop()  # before the CLI's imports: SIGINT/SIGTERM from the first moment are clean exits

from app.cli import main  # noqa: E402  # after the signal handlers, on purpose

sys.exit(main())

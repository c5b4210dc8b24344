"""``python -m uavrl ...``: the ``uavrl`` command."""

from uavrl.cli import main

raise SystemExit(main())

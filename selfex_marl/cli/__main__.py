"""``python -m selfex_marl.cli``: the ``selfex`` command."""

from selfex_marl.cli.main import main

raise SystemExit(main())

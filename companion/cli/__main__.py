"""``python -m companion.cli``: the ``companion`` command."""

from companion.cli import main

raise SystemExit(main())

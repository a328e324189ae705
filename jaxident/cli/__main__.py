"""``python -m jaxident.cli``: the ``jaxident`` command."""

from jaxident.cli import main

raise SystemExit(main())

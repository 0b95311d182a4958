"""``python -m mrhs_cli``: the same as the ``mrhs`` command."""

from . import main

raise SystemExit(main())

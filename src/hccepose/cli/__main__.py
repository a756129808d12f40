"""``python -m hccepose.cli`` (as torchrun runs it)."""

from hccepose.cli import main

raise SystemExit(main())

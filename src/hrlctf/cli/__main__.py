"""``python -m hrlctf.cli``: the ``hrlctf`` command."""

import sys

from .main import main

sys.exit(main())

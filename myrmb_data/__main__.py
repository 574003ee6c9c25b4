"""``python -m myrmb_data``: the same as the ``myrmb`` command."""

from myrmb_data.cli import main

main()

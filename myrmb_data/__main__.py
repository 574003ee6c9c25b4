"""``python -m myrmb_data``: the same as the ``myrmb`` command."""

from myrmb_data.entry import main

main()

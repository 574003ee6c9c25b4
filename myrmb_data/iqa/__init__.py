"""IQA methods (registry, weights, implementations) and their evaluation on MyRMB.

Importing any part of the package registers the built-in methods and their weight files
(``iqa.registry``), so that a weight file is known wherever it is looked up.
"""

from myrmb_data.iqa import registry  # noqa: F401

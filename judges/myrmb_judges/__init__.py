"""The frozen judges of MyRMB, as data: ``<task>-<seed>.pt`` beside this file, their record in
MANIFEST.json. The toolkit (``myrmb_data.judges.frozen``) pins their SHA-256 and loads them; nothing
here runs."""

__version__ = "1.0.0"

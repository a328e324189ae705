"""Studies beyond the paper (docs/STUDIES.md), one command each.

Run ``python -m jaxident.studies.<name> --help``.
"""

"""Sphinx configuration of the API reference (``make docs``: docs/_build/html)."""
import os
import sys

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..')))

project = 'wavebias_ros'
author = 'wavebias_ros developers'
extensions = ['sphinx.ext.autodoc', 'numpydoc']
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
autodoc_default_options = {'members': True, 'undoc-members': False}
autodoc_member_order = 'bysource'
html_theme = 'alabaster'
exclude_patterns = ['_build']
nitpicky = False

"""Sphinx configuration of the flexforce documentation.

The API reference is read from the numpydoc docstrings of the installed
packages: the ``flexforce-modules`` directive below documents every public
module of a package (every module whose name has no leading underscore),
so a new module appears in the reference without editing any page.
"""

import importlib
import pkgutil
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _installed_version

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

project = "flexforce"
author = "flexforce developers"
copyright = "flexforce developers"
try:
    release = _installed_version("flexforce")
except PackageNotFoundError:
    release = "unknown"

extensions = ["sphinx.ext.autodoc", "sphinx.ext.mathjax", "numpydoc"]

exclude_patterns = ["build", "README.md", "build.sh"]
html_theme = "alabaster"
html_theme_options = {"description": "hybrid force/position control of "
                                     "flexible-joint robots",
                      "page_width": "1100px"}

autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_typehints = "none"
# Members are listed by autodoc itself; numpydoc's autosummary tables of
# them would document each one twice.
numpydoc_show_class_members = False
numpydoc_xref_param_type = False
# Every cross-reference must resolve (with -W, an unresolved one fails the
# build), but for python-control's and scikit-fuzzy's names: without
# internet access there is no intersphinx inventory to link them to.
nitpicky = True
nitpick_ignore_regex = [(r"py:.*", r"(control|skfuzzy)(\..*)?")]


class FlexforceModules(SphinxDirective):
    """``.. flexforce-modules:: flexforce.blocks``: one section per module."""

    required_arguments = 1

    def run(self):
        package = importlib.import_module(self.arguments[0])
        names = sorted(info.name for info in pkgutil.iter_modules(
            package.__path__) if not info.name.startswith("_"))
        lines = []
        for name in names:
            module = f"{package.__name__}.{name}"
            lines += [f"``{module}``", "-" * (len(module) + 4), "",
                      f".. automodule:: {module}", ""]
        container = nodes.section()
        source = self.get_source_info()[0]
        nested_parse_with_titles(self.state, StringList(lines, source),
                                 container)
        return container.children


def setup(app):
    app.add_directive("flexforce-modules", FlexforceModules)
    return {"parallel_read_safe": True}

"""lopoly: the top of the project, above ``pipeline`` (build) and ``validator`` (render and judge).

``pipeline`` imports neither of the others and ``validator`` imports only ``pipeline``; what needs
both lives here: the ``lopoly`` command (``lopoly.cli``), the presets checked against both table
parsers (``lopoly.presets``).
"""

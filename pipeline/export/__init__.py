"""Export: the asset's USD (``usd``), its baked maps as files (``textures``, the ``images`` stage) over
OpenImageIO (``images``), and the folder helpers (``fileutil``)."""

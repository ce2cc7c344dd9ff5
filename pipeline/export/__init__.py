"""Export: the asset's USD (``usd``) and image files (``images``, OpenImageIO)."""

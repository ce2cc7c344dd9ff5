"""Environment: the ``cubemap`` stage (``reflections``): where the scene stands around an asset
(``placement``) and its reflection cube map (``cubemap``)."""

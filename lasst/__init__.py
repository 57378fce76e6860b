"""lasst: language-guided semantic style transfer of 3D indoor scenes."""

__version__ = "0.1.0"

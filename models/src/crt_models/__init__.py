from .generator import PRESETS, CRTGenerator, GeneratorConfig, get_config  # noqa: F401

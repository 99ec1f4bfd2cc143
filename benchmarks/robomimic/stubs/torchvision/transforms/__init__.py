"""Stand-in (see torchvision/__init__.py): the names robomimic imports, raising when used."""

from torchvision.transforms import functional  # noqa: F401


class _Unavailable:
    def __init__(self, *args, **kwargs):
        raise ImportError("torchvision.transforms: the benchmark's torchvision stand-in has no transforms")


Lambda = Compose = Normalize = Resize = CenterCrop = RandomCrop = ColorJitter = _Unavailable

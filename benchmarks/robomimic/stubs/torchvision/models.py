"""Stand-in (see torchvision/__init__.py): attribute access raises."""


def __getattr__(name: str):
    raise ImportError(f"torchvision.models.{name}: the benchmark's torchvision stand-in has no image models")

"""Stand-in (see torchvision/__init__.py): attribute access raises."""


def __getattr__(name: str):
    raise ImportError(f"torchvision.transforms.functional.{name}: not in the benchmark's torchvision stand-in")

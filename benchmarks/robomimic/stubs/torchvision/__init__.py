"""Stand-in: robomimic imports torchvision at module level for image observations; low-dim runs
never call it. Anything used from here raises."""

from torchvision import models, transforms  # noqa: F401

"""Command-line tools that run several nodes or whole pipelines: collect, evaluate, main job, study."""

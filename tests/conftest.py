from pathlib import Path

#: The shared datasets folder beside the checkout; tests that need it skip without it.
DATASETS = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"

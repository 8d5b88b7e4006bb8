import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

DESIGNS = sorted((ROOT / "designs").glob("*.toml"))


@pytest.fixture(params=DESIGNS, ids=[p.stem for p in DESIGNS])
def design_path(request):
    return request.param

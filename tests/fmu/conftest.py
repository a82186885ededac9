import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fmu_fixtures import lin_fmu, test_fmus, vendor_fmu  # noqa: E402,F401

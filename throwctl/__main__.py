import os
import sys

# `python -m throwctl` puts the working directory first on sys.path (like `python` without -P). In a lab folder
# that holds calibration records (./calibration/records) that directory would shadow the installed
# `calibration` package as a namespace package: drop it (the `throwctl` script does not have it either), unless
# it is the source tree itself.
_source = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if sys.path and sys.path[0] in ("", os.getcwd()) and os.path.realpath(os.getcwd()) != os.path.realpath(_source):
    del sys.path[0]

from throwctl.cli import main  # noqa: E402

sys.exit(main())

import sys

try:
    from .entry import main
except KeyboardInterrupt:  # the few milliseconds before the signal scope is installed
    print("codesign: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())

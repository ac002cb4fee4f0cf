"""Keep the agent's process lean: imported first by `python -m robot_agent`.

The agent needs no OpenSSL. Zenoh's TLS is rustls, inside Zenoh's own library, and every
hash the agent could use is built into CPython. But pydantic imports hmac, which imports
hashlib, which loads OpenSSL's libcrypto through `_hashlib`: 3.3 MiB of each agent's
resident memory (docs/agent-cost.md), on a robot's small computer as much as anywhere. A
None in sys.modules makes that one import fail, and hashlib and hmac then take CPython's
built-in hashes, as they are written to (their `except ImportError` branches).

Only the agent's entry point imports this; the services (the commander's HTTPS client,
say) keep OpenSSL.
"""

from __future__ import annotations

import sys

if "hashlib" not in sys.modules:  # too late once hashlib holds OpenSSL's constructors
    sys.modules.setdefault("_hashlib", None)  # type: ignore[arg-type]

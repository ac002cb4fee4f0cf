#!/bin/sh
# The image's entrypoint: runs the service as the unprivileged user mrcf (uid 10001).
# Started as root (the image's default), it first gives mrcf the writable directories a
# service is handed: /data (the data volume) and /credentials (the credentials service's
# bind mount, ./data/credentials, which the engine creates owned by root), then drops to
# mrcf with setpriv. MRCF_KEEP_ROOT=1 keeps root (the fault injector, which talks to the
# engine's socket). Started as another user (`docker run --user`), it changes nothing.
set -eu
if [ "$(id -u)" = 0 ] && [ "${MRCF_KEEP_ROOT:-}" != 1 ]; then
    for dir in /data /credentials; do
        if [ -d "$dir" ] && [ -w "$dir" ] && [ "$(stat -c %u "$dir")" != 10001 ]; then
            chown 10001:10001 "$dir"
        fi
    done
    exec setpriv --reuid=10001 --regid=10001 --init-groups -- "$@"
fi
exec "$@"

#!/bin/sh
# The image's base made from Debian's own packages, for machines that cannot pull
# python:3.11-slim-bookworm from Docker Hub but reach a Debian mirror (root, debootstrap, docker):
#   docker/base-from-debian.sh                      # makes swarm-lab-base:bookworm
#   docker build -f docker/Dockerfile --build-arg BASE=swarm-lab-base:bookworm -t swarm-lab .
# A minimal bookworm (debootstrap --variant=minbase) with Debian's Python 3.11 and venv. It
# trusts this machine's CA certificates (a TLS-intercepting proxy's too): the host's bundle is
# copied in and pip and Python's ssl are pointed at it (PIP_CERT, SSL_CERT_FILE).
# Environment: DEBIAN_MIRROR (default http://deb.debian.org/debian), HOST_CA (default
# /etc/ssl/certs/ca-certificates.crt). The image is labelled with this script's digest, so a
# caller can tell a base made by an older version of it.
set -eu
tag=${1:-swarm-lab-base:bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
ca=${HOST_CA:-/etc/ssl/certs/ca-certificates.crt}
digest=$(sha256sum "$0" | cut -c1-16)

die() { echo "base-from-debian: $*" >&2; exit 2; }
[ "$(id -u)" = 0 ] || die "needs root (debootstrap makes device nodes and chroots)"
command -v debootstrap >/dev/null || die "debootstrap is missing: apt-get install debootstrap"
command -v docker >/dev/null || die "the docker CLI is missing"
[ -r "$ca" ] || die "no CA bundle at $ca (set HOST_CA)"

dir=$(mktemp -d /tmp/swarm-lab-base.XXXXXX)
cleanup() {
  for m in proc sys dev/pts; do umount "$dir/$m" 2>/dev/null || true; done  # an interrupted run
  rm -rf "$dir"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
log="$dir.log"
echo "base-from-debian: debootstrap bookworm from $mirror (log: $log)" >&2
if ! debootstrap --variant=minbase --include=python3,python3-venv bookworm "$dir" "$mirror" \
    >"$log" 2>&1; then
  tail -n 15 "$log" >&2
  die "debootstrap failed (log: $log)"
fi
# What the official image has too: the point-release updates and the security archive.
cat >"$dir/etc/apt/sources.list" <<EOF
deb $mirror bookworm main
deb $mirror bookworm-updates main
deb ${mirror%/debian}/debian-security bookworm-security main
EOF
# Security fixes now, as the official image has them (Python's too).
if ! LC_ALL=C DEBIAN_FRONTEND=noninteractive chroot "$dir" sh -c \
    'apt-get update -qq && apt-get upgrade -y -qq' >"$log" 2>&1; then
  tail -n 15 "$log" >&2
  die "apt-get upgrade in the new base failed (log: $log)"
fi
mkdir -p "$dir/etc/ssl/certs"
cp "$ca" "$dir/etc/ssl/certs/ca-certificates.crt"
# No packages' archives, lists, docs or logs in the image.
rm -rf "$dir"/var/cache/apt/archives/*.deb "$dir"/var/cache/apt/*.bin "$dir"/var/lib/apt/lists/* \
  "$dir"/usr/share/doc/* "$dir"/usr/share/man/* "$dir"/usr/share/info/* "$dir"/var/log/*
tar -C "$dir" -c . | docker import \
  -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  -c 'ENV LANG=C.UTF-8' \
  -c 'ENV SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt' \
  -c 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' \
  -c "LABEL org.swarm-lab.base-script=$digest" \
  -c 'CMD ["python3"]' - "$tag" >/dev/null
rm -f "$log"
echo "base-from-debian: made $tag ($(docker image inspect -f '{{.Size}}' "$tag" | \
  awk '{printf "%.0f MB", $1 / 1e6}'))" >&2

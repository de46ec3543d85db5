#!/usr/bin/env bash
# Hardware check for a FireWire IIDC camera (The Imaging Source DFK 21AF04 on the reference
# mower). Run it on the mower (or any Linux box) with the camera plugged in:
#
#   hw/check-dc1394.sh [GUID] [FPS]
#
# It checks the FireWire stack, lists the cameras libdc1394 sees (`grassd cameras`), then runs
# the camera through grassd's real capture pipeline for ~4 s (the #[ignore]d test
# `a_real_dfk_21af04_delivers_640x480_frames_at_its_configured_rate`), prints the measured frame
# rate and the per-camera counters, and writes the last frame to dc1394-last-frame.png.
# See hw/README.md ("FireWire check") for what a good result looks like.
set -euo pipefail
cd "$(dirname "$0")/.."

fps="${2:-30}"
echo "== FireWire stack"
if ls /dev/fw* >/dev/null 2>&1; then
  ls -l /dev/fw*
else
  echo "no /dev/fw* nodes: is the firewire-ohci module loaded (lsmod | grep firewire)? is the camera powered?" >&2
  exit 1
fi
for f in /dev/fw*; do
  # The host controller's own node is root-only by design and not what libdc1394 opens.
  if [ "$(cat "/sys/bus/firewire/devices/$(basename "$f")/is_local" 2>/dev/null)" = 1 ]; then
    continue
  fi
  if [ ! -r "$f" ] || [ ! -w "$f" ]; then
    echo "warning: $f is not read/writable by $(id -un); add a udev rule (hw/udev) or run as root" >&2
  fi
done

echo "== cameras libdc1394 can see"
cargo build --quiet --features dc1394 --bin grassd
./target/debug/grassd cameras --no-gige

guid="${1:-}"
if [ -z "$guid" ]; then
  guid="$(./target/debug/grassd cameras --no-gige | sed -n 's/.*guid = "\(0x[0-9a-f]*\)".*/\1/p' | head -n1)"
fi
if [ -z "$guid" ]; then
  echo "no FireWire camera found; pass its GUID as the first argument" >&2
  exit 1
fi

echo "== capturing from $guid at $fps fps for ~4 s through the grassd pipeline"
GRASSD_DC1394_GUID="$guid" GRASSD_DC1394_FPS="$fps" GRASSD_HW_PNG="$PWD/dc1394-last-frame.png" \
  cargo test --quiet --features dc1394 --test capture -- --ignored --nocapture \
  a_real_dfk_21af04_delivers_640x480_frames_at_its_configured_rate
echo "== done: look at $PWD/dc1394-last-frame.png (grass must be green, not purple)"

#!/usr/bin/env sh
# Installs Mesa's Vulkan drivers (lavapipe, a software Vulkan implementation on the CPU) and the Vulkan loader,
# which burn-wgpu needs on a machine without a GPU. Debian / Ubuntu; uses sudo when not root. Does nothing when a
# Vulkan driver manifest is already present.
set -eu
if ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1 && ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
  echo "install-vulkan: a Vulkan driver and loader are already installed"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get install -y -q --no-install-recommends mesa-vulkan-drivers libvulkan1; then
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends mesa-vulkan-drivers libvulkan1
fi
echo "install-vulkan: installed mesa-vulkan-drivers and libvulkan1"

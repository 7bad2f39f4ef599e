#!/usr/bin/env bash
# Installs the background photographs of the synthetic "photo" domain (branchseg.data.backgrounds):
# three of Debian's wallpaper packages, about 140 MB. Needs root (apt-get); run once per machine.
set -euo pipefail
packages=(lomiri-wallpapers-16.04 mate-backgrounds plasma-workspace-wallpapers)
if dpkg -s "${packages[@]}" >/dev/null 2>&1; then
  echo "background photographs already installed (${packages[*]})"
  exit 0
fi
echo "==> apt-get install ${packages[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${packages[@]}" >/dev/null
echo "installed ${packages[*]}"

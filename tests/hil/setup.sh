#!/bin/bash
# Prepare the trimouse HIL rig (idempotent; fast when cached):
#   - installs qemu-system-x86, busybox-static, kmod from the Debian archive when missing,
#   - downloads the Debian 12 kernel package (whatever linux-image-amd64 depends on now),
#     keeps vmlinuz and the ~22 needed modules in tests/hil/cache/, drops the rest,
#   - builds tests/hil/cache/initrd.gz (busybox + modules + tests/hil/init).
# Usage: tests/hil/setup.sh            (as root, or with the tools already installed)
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
CACHE=${TRIMOUSE_HIL_CACHE:-$HERE/cache}
mkdir -p "$CACHE"
export DEBIAN_FRONTEND=noninteractive

need_pkgs=()
command -v qemu-system-x86_64 >/dev/null || need_pkgs+=(qemu-system-x86)
[ -x /bin/busybox ] && /bin/busybox --list 2>/dev/null | grep -qx cpio || need_pkgs+=(busybox-static)
command -v depmod >/dev/null || need_pkgs+=(kmod)
apt_updated=0
if [ ${#need_pkgs[@]} -gt 0 ]; then
  apt-get update -qq; apt_updated=1
  apt-get install -y -qq --no-install-recommends "${need_pkgs[@]}"
fi

MODS="usb-common usbcore xhci-hcd xhci-pci ehci-hcd ehci-pci hid usbhid hid-generic evdev virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev virtio_pci 9pnet 9pnet_virtio netfs fscache 9p virtio_input"

if [ ! -s "$CACHE/vmlinuz" ] || [ ! -s "$CACHE/mods/order" ]; then
  [ $apt_updated = 1 ] || { apt-get update -qq || true; }
  KPKG=$(apt-cache depends linux-image-amd64 | sed -n 's/.*Depends: \(linux-image-[0-9].*-amd64\)$/\1/p' | sed -n 1p)
  [ -n "$KPKG" ] || { echo "setup.sh: cannot resolve the kernel package of linux-image-amd64" >&2; exit 1; }
  KV=${KPKG#linux-image-}
  rm -rf "$CACHE/debs" "$CACHE/kroot" "$CACHE/mods"; mkdir -p "$CACHE/debs" "$CACHE/mods"
  (cd "$CACHE/debs" && apt-get download -qq "$KPKG")
  dpkg -x "$CACHE"/debs/"$KPKG"_*.deb "$CACHE/kroot"
  K=$CACHE/kroot/lib/modules/$KV
  [ -s "$K/modules.dep" ] || depmod -b "$CACHE/kroot" "$KV"
  : > "$CACHE/mods/order.tmp"
  for m in $MODS; do
    f=$(grep -E "(^|/)$m\.ko(\.xz|\.zst)?:" "$K/modules.dep" | cut -d: -f1 || true)
    if [ -z "$f" ]; then echo "setup.sh: module $m not found (built in?)"; continue; fi
    case $f in
      *.xz) xz -dc "$K/$f" > "$CACHE/mods/$m.ko";;
      *.zst) zstd -dc "$K/$f" > "$CACHE/mods/$m.ko";;
      *) cp "$K/$f" "$CACHE/mods/$m.ko";;
    esac
    echo "$m" >> "$CACHE/mods/order.tmp"
  done
  cp "$CACHE/kroot/boot/vmlinuz-$KV" "$CACHE/vmlinuz"
  echo "$KV" > "$CACHE/kernel-version"
  mv "$CACHE/mods/order.tmp" "$CACHE/mods/order"
  rm -rf "$CACHE/kroot" "$CACHE/debs"   # 400 MB unpacked; only vmlinuz and the modules are needed
fi

# initramfs: rebuilt when init or the module set changes
# sed reads all of busybox's usage text: `| head -1` would end busybox with SIGPIPE, which
# pipefail turns into an abort of this script (seen: the initrd was never built)
BB_VERSION=$(/bin/busybox 2>&1 | sed -n 1p || true)
STAMP=$( (cat "$HERE/init" "$CACHE/mods/order"; echo "$BB_VERSION") | md5sum | cut -d' ' -f1)
if [ ! -s "$CACHE/initrd.gz" ] || [ "$(cat "$CACHE/initrd.stamp" 2>/dev/null)" != "$STAMP" ]; then
  R=$CACHE/initrd_root
  rm -rf "$R"; mkdir -p "$R"/{bin,sbin,proc,sys,dev,host,mods,tmp}
  cp /bin/busybox "$R/bin/busybox"
  for a in sh mount umount insmod mkdir cat echo ls sleep chroot poweroff reboot dmesg mknod ln uname date tr sed cut sync; do
    ln -sf busybox "$R/bin/$a"
  done
  cp "$CACHE"/mods/*.ko "$CACHE/mods/order" "$R/mods/"
  cp "$HERE/init" "$R/init"; chmod +x "$R/init"
  (cd "$R" && find . | /bin/busybox cpio -o -H newc 2>/dev/null | gzip -1) > "$CACHE/initrd.gz.tmp"
  mv "$CACHE/initrd.gz.tmp" "$CACHE/initrd.gz"
  echo "$STAMP" > "$CACHE/initrd.stamp"
  rm -rf "$R"
fi
echo "setup.sh: rig ready: $(command -v qemu-system-x86_64), kernel $(cat "$CACHE/kernel-version"), $(du -h "$CACHE/initrd.gz" | cut -f1) initrd"

"""Check the extension in a real Blender binary (Debian 13's blender 4.3), headless and in a window.

    python3 scripts/real_blender [--zip PATH] [--keep-root] [--only a,b,h,c,d,e,f,g]   (as root)

See docs/real_blender.md. Builds (once) a Debian 13 root with debootstrap outside the checkout, then
runs Blender inside it with chroot and prints one "PASS ..."/"FAIL ..." line per check.

    __main__.py   the command line: options, the root and the zip side by side, the checks in order
    chroot.py     the Debian root: debootstrap, packages, mounts, running a command inside
    files.py      the files the checks make and read (sphere STL, the zip, PLY and PNG headers)
    session.py    one run's checks (a-h), each a PASS/FAIL line
    driver.py     the script Blender runs in the window (copied into the root, never imported here)
"""

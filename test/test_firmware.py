"""
The firmware: native C protocol test on the shared vectors, and AVR builds.

Needs make, gcc, libc6-dev and Debian's gcc-avr, avr-libc, arduino-core-avr and
arduino-mk (`make test` installs them); a missing one fails its tests in one line
naming the package, never skips them. Everything is built under tmp_path.
"""

import pathlib
import re
import shutil
import subprocess

import pytest

from wmr_backstepping.hardware import protocol

ROOT = pathlib.Path(__file__).resolve().parent.parent
FIRMWARE = ROOT / 'firmware'
VECTORS = ROOT / 'test' / 'vectors' / 'serial_protocol.json'
HEADER = FIRMWARE / 'wmr_firmware' / 'wmr_protocol.h'

# Debian package -> the command or file of it that the build uses.
NATIVE = {'make': 'make', 'gcc': 'cc', 'libc6-dev': '/usr/include/stdio.h'}
AVR = {'make': 'make', 'gcc-avr': 'avr-gcc', 'avr-libc': '/usr/lib/avr/include/avr/io.h',
       'arduino-core-avr': '/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h',
       'arduino-mk': '/usr/share/arduino/Arduino.mk'}


def _require(packages):
    """Fail, in one line naming what to install, when a package the build needs is missing."""
    missing = [package for package, probe in packages.items()
               if not (pathlib.Path(probe).is_file() if probe.startswith('/')
                       else shutil.which(probe))]
    if missing:
        names = ' '.join(missing)
        pytest.fail(f'missing Debian package(s) {names}: run '
                    f'`sudo apt-get install --no-install-recommends {names}`', pytrace=False)


def _make(tmp_path, *targets, timeout=300):
    return subprocess.run(
        ['make', '-C', str(FIRMWARE), f'BUILD_DIR={tmp_path}', f'VECTORS={VECTORS}', *targets],
        capture_output=True, text=True, timeout=timeout)


def test_native_protocol_core_passes_the_shared_vectors(tmp_path):
    _require(NATIVE)
    result = _make(tmp_path, 'test')
    assert result.returncode == 0, result.stdout + result.stderr
    summary = re.search(r'^(\d+) passed, (\d+) failed$', result.stdout, re.MULTILINE)
    assert summary, result.stdout
    assert int(summary.group(1)) > 100 and int(summary.group(2)) == 0


def test_native_test_fails_on_a_wrong_vector(tmp_path):
    _require(NATIVE)
    # The C test must be able to fail: feed it a vector file with one CRC altered.
    binary = tmp_path / 'native' / 'test_wmr_protocol'
    assert _make(tmp_path, str(binary)).returncode == 0
    text = VECTORS.read_text(encoding='utf-8')
    broken = tmp_path / 'broken.json'
    broken.write_text(text.replace('"crc": 3421780262', '"crc": 3421780263', 1),
                      encoding='utf-8')
    result = subprocess.run([str(binary), str(broken)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 1
    assert '1 failed' in result.stdout


def test_c_header_constants_match_python():
    header = HEADER.read_text(encoding='utf-8')

    def define(name):
        match = re.search(rf'\b{name}\s*=\s*(0x[0-9A-Fa-f]+|\d+)', header) or \
            re.search(rf'#define {name} \(?(0x[0-9A-Fa-f]+|\d+)', header)
        assert match, name
        return int(match.group(1), 0)

    assert define('WMR_PROTOCOL_VERSION') == protocol.PROTOCOL_VERSION
    assert define('WMR_MAX_FRAME') == protocol.MAX_FRAME_SIZE
    for msg_type in protocol.MsgType:
        assert define(f'WMR_MSG_{msg_type.name}') == int(msg_type), msg_type
    for flag in (protocol.StatusFlag.BOOT, protocol.StatusFlag.WATCHDOG,
                 protocol.StatusFlag.COUNTERS_ZEROED, protocol.StatusFlag.SATURATED):
        assert define(f'WMR_STATUS_{flag.name}') == int(flag)
    for result in protocol.AckResult:
        assert define(f'WMR_ACK_{result.name}') == int(result)
    for board in protocol.Board:
        assert define(f'WMR_BOARD_{board.name}') == int(board)


def test_sketch_builds_for_uno_leonardo_and_yun(tmp_path):
    _require(AVR)
    result = _make(tmp_path, '-j2', 'boards')
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for board in ('uno', 'leonardo', 'yun'):
        hex_file = tmp_path / board / 'wmr_firmware.hex'
        assert hex_file.is_file(), board
        lines = hex_file.read_text(encoding='ascii').split()
        assert len(lines) > 100 and all(line.startswith(':') for line in lines)
        assert lines[-1] == ':00000001FF'  # Intel HEX end-of-file record
    # Only our own sources may warn; the Arduino core's deprecation noise is not ours.
    own = [line for line in result.stderr.splitlines()
           if 'wmr_firmware.ino' in line or 'wmr_protocol.' in line]
    assert not [line for line in own if 'warning' in line or 'error' in line], own
    assert not list((FIRMWARE / 'wmr_firmware').glob('build-*'))

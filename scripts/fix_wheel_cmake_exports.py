"""Point the ros-jazzy wheels' CMake exports at this machine's Python and NumPy headers.

The wheels are built on a manylinux host, and each message package's
``share/<pkg>/cmake/*__rosidl_generator_pyExport.cmake`` records that host's include
directories (``/opt/python/cp311-cp311/include/python3.11`` and its NumPy's
``numpy/_core/include``).  A package that depends on those messages (star_ros
depends on std_msgs) links against the imported target, and CMake refuses a target whose
include directory does not exist.  This rewrites each such entry that does not exist here to
the running interpreter's include directory or NumPy's, and leaves every other entry alone, so
running it again changes nothing.

Usage: python fix_wheel_cmake_exports.py PREFIX   (PREFIX: the venv the wheels are installed in)
"""
import re
import sys
import sysconfig
from pathlib import Path

import numpy

PROPERTY = re.compile(r'(INTERFACE_INCLUDE_DIRECTORIES ")([^"]*)(")')


def local_directory(entry, python_include, numpy_include):
    """The local replacement for a missing include directory, or the entry unchanged."""
    if Path(entry).exists():
        return entry
    if re.search(r'/include/python3\.\d+$', entry):
        return python_include
    if re.search(r'/numpy/(_core|core)/include$', entry):
        return numpy_include
    return entry


def fix_file(path, python_include, numpy_include):
    """Rewrite the missing Python/NumPy include entries of one export file; True if changed."""
    text = path.read_text()

    def rewrite(match):
        entries = [local_directory(e, python_include, numpy_include)
                   for e in match.group(2).split(';')]
        return match.group(1) + ';'.join(entries) + match.group(3)

    fixed = PROPERTY.sub(rewrite, text)
    if fixed != text:
        path.write_text(fixed)
    return fixed != text


def main(argv):
    if len(argv) != 2:
        sys.exit(__doc__.strip().splitlines()[-1])
    prefix = Path(argv[1])
    if not (prefix / 'share').is_dir():
        sys.exit(f'{prefix}: no share/ directory; is this the prefix the ros-jazzy wheels are in?')
    python_include = sysconfig.get_paths()['include']
    numpy_include = numpy.get_include()
    for needed in (Path(python_include) / 'Python.h', Path(numpy_include) / 'numpy'):
        if not needed.exists():
            sys.exit(f'{needed} is missing: the rosidl Python type support needs the Python and '
                     f'NumPy headers (on Debian/Ubuntu: apt install python3-dev)')
    exports = sorted(prefix.glob('share/*/cmake/*__rosidl_generator_pyExport.cmake'))
    changed = [p for p in exports if fix_file(p, python_include, numpy_include)]
    print(f'{len(changed)} of {len(exports)} rosidl Python export files pointed at '
          f'{python_include} and {numpy_include}')


if __name__ == '__main__':
    main(sys.argv)

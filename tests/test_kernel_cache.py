"""numba's cache of flexforce's functions follows every compiled source.

numba alone reloads a kernel whose own file is unchanged even when a
function it calls in another module has changed (robot.py under the
plant): blocks.kernel_cache puts a digest of all of flexforce's compiled
sources into the stamp of each of its functions.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

from numba import njit

from flexforce.blocks import kernel_cache, robot
from flexforce.blocks.kernel_cache import (PackageStampLocator,
                                           compiled_sources_digest)


@njit(cache=True)
def outside_flexforce(a):
    return 2.0 * a


def test_digest_follows_the_files_that_compile_and_only_them(tmp_path):
    package = tmp_path / "package"
    package.mkdir()
    kernels = package / "kernels.py"
    kernels.write_text("from numba import njit\n\n@njit\ndef f(x):\n"
                       "    return x\n")
    command = package / "command.py"
    command.write_text("print('hello')\n")
    digest = compiled_sources_digest.__wrapped__
    before = digest((package,))
    command.write_text("print('hello, world')\n")
    assert digest((package,)) == before
    kernels.write_text(kernels.read_text().replace("return x", "return 2 * x"))
    assert digest((package,)) != before


def test_flexforce_functions_carry_the_digest_and_others_do_not():
    locator = robot.dot3._cache._impl.locator
    assert isinstance(locator, PackageStampLocator)
    stamp = locator.get_source_stamp()
    assert stamp[1] == compiled_sources_digest()
    assert not isinstance(outside_flexforce._cache._impl.locator,
                          PackageStampLocator)


_LOAD = """
import sys
import numpy as np
import flexforce.blocks.kernel_cache as kernel_cache
if sys.argv[1] == "edited":
    kernel_cache.compiled_sources_digest = lambda: "another digest"
from flexforce.blocks import robot
robot.dot3(np.ones(3), np.ones(3))
print(sum(robot.dot3.stats.cache_hits.values()))
"""


def test_a_changed_digest_compiles_again_and_the_same_one_loads(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def hits(version):
        run = subprocess.run([sys.executable, "-c", _LOAD, version], env=env,
                             capture_output=True, text=True, check=True)
        return int(run.stdout.split()[-1])

    assert hits("original") == 0      # compiled, saved
    assert hits("original") == 1      # loaded
    assert hits("edited") == 0        # as after an edit to robot.py
    assert hits("edited") == 1


def test_no_writable_cache_of_numba_falls_back_to_the_temporary_directory(
        monkeypatch, tmp_path):
    monkeypatch.setattr(kernel_cache._CacheImpl, "_locator_classes",
                        [PackageStampLocator])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    locator = PackageStampLocator.from_function(robot.dot3.py_func,
                                                robot.__file__)
    assert locator.get_cache_path().startswith(str(tmp_path))
    assert locator.get_source_stamp()[1] == compiled_sources_digest()


_TWO_NAMES = """
import sys
import numpy as np
from flexforce.blocks import kernel_cache
# The sources under a second name too, as pytest --doctest-modules blocks
# imports them from a checkout.
sys.path.insert(0, str(kernel_cache.PACKAGE_DIRECTORIES[0].parent))
import blocks.robot
from flexforce.blocks import robot
print(robot.dot3(np.ones(3), np.ones(3)),
      blocks.robot.dot3(np.ones(3), np.ones(3)))
"""


def test_sources_imported_under_two_names_still_compile(tmp_path):
    # Each name registers a locator class of its own; each used to wrap
    # the other's, without end (RecursionError).
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", _TWO_NAMES], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["3.0", "3.0"]

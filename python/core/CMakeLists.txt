# rpgpe._core: the numerical core of common/ (and proto/'s conversions, for the in-process
# trainer) as a CPython extension module, built with pybind11 (Debian's pybind11-dev).
#
# The same numbers as the C++ workers: the module links the very rpgpe_common library the
# workers link, so every kernel compiles once, with one set of flags (common/CMakeLists.txt:
# the build type's optimization, -O2 in deploy/build.sh's RelWithDebInfo; x86-64's baseline
# SSE2 without -march, so no fused multiply-adds; -O3 -ffp-contract=off for the random
# streams, the sampler and the estimator). The libraries it links are compiled position
# independent (-fPIC, with -fno-semantic-interposition so that GCC inlines within a file as it
# does without -fPIC); neither changes a floating-point operation.
#
# Built by the tree's `all` (python/CMakeLists.txt installs the SDK with it) or, without a
# build tree, by the SDK's own `pip install ./python` (python/setup.py runs CMake for this
# target alone).
find_package(pybind11 2.6 CONFIG REQUIRED)
foreach(lib rpgpe_common rpgpe_proto rpgpe_service rpgpe_convert)
  set_target_properties(${lib} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  target_compile_options(${lib} PRIVATE -fno-semantic-interposition)
endforeach()
# NO_EXTRAS: none of pybind11's link-time optimization or stripping (the module's code is
# compiled like the rest of the tree); symbols hidden as pybind11 recommends.
pybind11_add_module(rpgpe_core MODULE NO_EXTRAS core_module.cc fork_guard.cc trainer_binding.cc
                    policy_binding.cc)
set_target_properties(rpgpe_core PROPERTIES OUTPUT_NAME _core CXX_VISIBILITY_PRESET hidden
                      LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python-core)
target_link_libraries(rpgpe_core PRIVATE rpgpe_convert rpgpe_common)

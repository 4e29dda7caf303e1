# The Python SDK (package rpgpe, docs/python.md): a venv in the build tree with the package
# installed by the documented command, and the pytest suite (tests/python) as one ctest entry.
#
#   BUILD/python-venv/          /usr/bin/python3 -m venv --system-site-packages (Debian's
#                               python3-grpcio, python3-protobuf, python3-numpy, python3-pytest,
#                               python3-matplotlib; no PyPI)
#   python_sdk_test             BUILD/python-venv/bin/python -m pytest tests/python
#
# The tests start the build's own rpgpe-coordinator and rpgpe-worker (built by `all`). In a
# sanitizer build they run too: the C++ binaries they drive and the extension rpgpe._core are
# then sanitized, and Python clients and workers send the coordinator traffic the C++ tests do
# not (RPGPE_SANITIZED=1 stretches the tests' waits; no test asserts on time).
option(RPGPE_PYTHON_SDK "Install the Python SDK into a venv in the build tree and test it" ON)
# The extension alone (python/core): what the SDK's own `pip install ./python` builds.
option(RPGPE_PYTHON_CORE "Build the Python extension rpgpe._core (python/core)" ${RPGPE_PYTHON_SDK})
# Debian's interpreter, never a pyenv one first on PATH (it lacks Debian's python3-* packages).
set(RPGPE_SDK_PYTHON /usr/bin/python3 CACHE FILEPATH "Interpreter the SDK's venv is made from")
if(RPGPE_PYTHON_CORE OR RPGPE_PYTHON_SDK)
  set(PYBIND11_FINDPYTHON ON)
  if(NOT Python_EXECUTABLE)
    set(Python_EXECUTABLE ${RPGPE_SDK_PYTHON})
  endif()
  add_subdirectory(core)
endif()
if(NOT RPGPE_PYTHON_SDK)
  return()
endif()

execute_process(
  COMMAND ${RPGPE_SDK_PYTHON} -c
          "import ensurepip, venv, setuptools, wheel, grpc, google.protobuf, numpy, pytest, matplotlib, jsonschema, tqdm"
  RESULT_VARIABLE sdk_python_ok OUTPUT_QUIET ERROR_VARIABLE sdk_python_error)
if(NOT sdk_python_ok EQUAL 0)
  message(FATAL_ERROR
          "The Python SDK needs ${RPGPE_SDK_PYTHON} with Debian's python3-venv, python3-setuptools, "
          "python3-wheel, python3-grpcio, python3-protobuf, python3-numpy, python3-pytest, "
          "python3-matplotlib, python3-jsonschema (tests/python/test_output_schema.py) and python3-tqdm ("
          "deploy/install-deps.sh installs them), or -DRPGPE_PYTHON_SDK=OFF:\n"
          "${sdk_python_error}")
endif()
find_program(GRPC_PYTHON_PLUGIN grpc_python_plugin REQUIRED)

set(RPGPE_SDK_VENV ${PROJECT_BINARY_DIR}/python-venv)
set(venv_stamp ${RPGPE_SDK_VENV}/created.stamp)
set(install_stamp ${RPGPE_SDK_VENV}/rpgpe-installed.stamp)
file(GLOB_RECURSE sdk_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/rpgpe/*.py)

add_custom_command(
  OUTPUT ${venv_stamp}
  COMMAND ${CMAKE_COMMAND} -E rm -rf ${RPGPE_SDK_VENV}
  COMMAND ${RPGPE_SDK_PYTHON} -m venv --system-site-packages ${RPGPE_SDK_VENV}
  COMMAND ${CMAKE_COMMAND} -E touch ${venv_stamp}
  COMMENT "Creating the Python SDK's venv (${RPGPE_SDK_VENV})"
  VERBATIM)
# The README's install command, from the repository root. pip builds the local directory in
# place (python/build/, git-ignored); setup.py generates the gRPC stubs from the proto.
add_custom_command(
  OUTPUT ${install_stamp}
  COMMAND ${CMAKE_COMMAND} -E env PIP_DISABLE_PIP_VERSION_CHECK=1
          PROTOC=$<TARGET_FILE:protobuf::protoc> GRPC_PYTHON_PLUGIN=${GRPC_PYTHON_PLUGIN}
          RPGPE_CORE_EXTENSION=$<TARGET_FILE:rpgpe_core>
          ${RPGPE_SDK_VENV}/bin/pip install --quiet --no-index --no-build-isolation ./python
  COMMAND ${CMAKE_COMMAND} -E touch ${install_stamp}
  DEPENDS ${venv_stamp} ${sdk_sources} rpgpe_core ${CMAKE_CURRENT_SOURCE_DIR}/rpgpe/py.typed
          ${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml ${CMAKE_CURRENT_SOURCE_DIR}/setup.py
          ${PROJECT_SOURCE_DIR}/proto/rpgpe/v1/rpgpe.proto
  WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}
  COMMENT "Installing the rpgpe Python SDK into ${RPGPE_SDK_VENV}"
  VERBATIM)
add_custom_target(rpgpe_python_sdk ALL DEPENDS ${install_stamp})

set(sdk_test_env
    "RPGPE_BUILD_DIR=${PROJECT_BINARY_DIR}" "RPGPE_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
    "PYTHONDONTWRITEBYTECODE=1")
if(RPGPE_SANITIZE)
  # The extension rpgpe._core is sanitized too, and Debian's python is not: the interpreter
  # loads the sanitizers' runtimes first (LD_PRELOAD), as ASan requires of a program that
  # loads instrumented code. Every process of the suite inherits it (the Python workers load
  # the extension; the C++ binaries link the same runtimes, so for them it changes nothing).
  # No leak check in this suite: the interpreter keeps what it allocated until exit by design,
  # so LeakSanitizer would report every Python process; the C++ binaries' leaks are checked by
  # the C++ suites, which start the same binaries with detect_leaks=1 (tests/run.sh).
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libasan.so
                  OUTPUT_VARIABLE asan_runtime OUTPUT_STRIP_TRAILING_WHITESPACE)
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-file-name=libubsan.so
                  OUTPUT_VARIABLE ubsan_runtime OUTPUT_STRIP_TRAILING_WHITESPACE)
  list(APPEND sdk_test_env "RPGPE_SANITIZED=1" "LD_PRELOAD=${asan_runtime}:${ubsan_runtime}"
       "ASAN_OPTIONS=detect_leaks=0:abort_on_error=1")
endif()
add_test(NAME python_sdk_test
         COMMAND ${RPGPE_SDK_VENV}/bin/python -m pytest ${PROJECT_SOURCE_DIR}/tests/python -q
                 -p no:cacheprovider
         WORKING_DIRECTORY ${PROJECT_BINARY_DIR})
# It runs coordinators, workers and rollout pools of its own: two of ctest's slots; long, so
# it starts early (tests/CMakeLists.txt "scheduling").
set_tests_properties(python_sdk_test PROPERTIES TIMEOUT 1500 LABELS "e2e;python"
                     ENVIRONMENT "${sdk_test_env}" PROCESSORS 2)
if(RPGPE_SANITIZE)
  set_tests_properties(python_sdk_test PROPERTIES COST 170)
else()
  set_tests_properties(python_sdk_test PROPERTIES COST 55)
endif()

# The documented install from a clean copy of the sources, the extension compiled by setup.py
# itself, and its history against `rpgpe local` (tests/python/check_install.py). Only in the
# regular build: it compiles the extension as a user's install does (RelWithDebInfo -O2, no
# sanitizers), whatever this tree's flags. About a minute of two cores.
if(NOT RPGPE_SANITIZE)
  add_test(NAME python_sdk_install_test
           COMMAND ${RPGPE_SDK_PYTHON} ${PROJECT_SOURCE_DIR}/tests/python/check_install.py
                   ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR}
           WORKING_DIRECTORY ${PROJECT_BINARY_DIR})
  set_tests_properties(python_sdk_install_test PROPERTIES TIMEOUT 900 LABELS "python"
                       PROCESSORS 2 COST 50)
endif()

"""Build hook of the rpgpe package: generates the gRPC stubs at build time.

Metadata lives in pyproject.toml; this file only adds a build_py step that runs

    protoc -I PROTO_ROOT --python_out=OUT --grpc_python_out=OUT \
        --plugin=protoc-gen-grpc_python=GRPC_PYTHON_PLUGIN rpgpe/v1/rpgpe.proto

into OUT = BUILD_LIB/rpgpe/_proto, so that the package holds
rpgpe/_proto/rpgpe/v1/rpgpe_pb2.py and rpgpe_pb2_grpc.py, and rewrites the
service stub's import of the messages (`from rpgpe.v1 import rpgpe_pb2`) to
`from rpgpe._proto.rpgpe.v1 import rpgpe_pb2`. The protobuf file name
registered in the descriptor pool stays "rpgpe/v1/rpgpe.proto", as in C++.

Where the .proto is found, first match wins:
  1. $RPGPE_PROTO: the path of rpgpe.proto itself;
  2. ../proto/rpgpe/v1/rpgpe.proto next to this file (a build from the
     repository: pip >= 21.3 builds a local directory in place);
  3. $RPGPE_SOURCE_DIR/proto/rpgpe/v1/rpgpe.proto.
Tools: $PROTOC (default: protoc on PATH) and $GRPC_PYTHON_PLUGIN (default:
grpc_python_plugin on PATH). Debian's python3-grpc-tools is NOT used: its
bundled protoc predates proto3 `optional`, which rpgpe.proto uses.
"""

import os
import shutil
import subprocess
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_NAME = os.path.join("rpgpe", "v1", "rpgpe.proto")
GENERATED_PACKAGE = ("rpgpe", "_proto")  # stubs go to rpgpe/_proto/rpgpe/v1/


def find_proto():
    """(proto root directory, candidates tried): the root holds rpgpe/v1/rpgpe.proto."""
    candidates = []
    explicit = os.environ.get("RPGPE_PROTO")
    if explicit:
        candidates.append(os.path.abspath(explicit))
    candidates.append(os.path.join(HERE, "..", "proto", PROTO_NAME))
    source_dir = os.environ.get("RPGPE_SOURCE_DIR")
    if source_dir:
        candidates.append(os.path.join(source_dir, "proto", PROTO_NAME))
    for candidate in candidates:
        candidate = os.path.normpath(candidate)
        if os.path.isfile(candidate):
            # The root is three levels up from .../rpgpe/v1/rpgpe.proto, so that the
            # import path (and the descriptor's file name) is rpgpe/v1/rpgpe.proto.
            if not candidate.endswith(os.sep + PROTO_NAME):
                raise SystemExit(
                    f"rpgpe setup: RPGPE_PROTO must end in {PROTO_NAME}, got {candidate}")
            root = candidate[: -len(PROTO_NAME)]
            return root, candidates
    return None, candidates


def find_tool(env_name, program):
    path = os.environ.get(env_name) or shutil.which(program)
    if not path or not os.access(path, os.X_OK):
        raise SystemExit(
            f"rpgpe setup: {program} not found (set ${env_name}, or install Debian's "
            f"{'protobuf-compiler' if program == 'protoc' else 'protobuf-compiler-grpc'})")
    return path


class BuildPyWithStubs(build_py):
    """build_py, then the gRPC stubs into the build directory (never the source tree)."""

    def run(self):
        # pip builds a local directory in place: start from an empty build/lib/rpgpe, so that
        # a module deleted from the sources does not live on in the wheel.
        shutil.rmtree(os.path.join(self.build_lib, "rpgpe"), ignore_errors=True)
        super().run()
        self.generate_stubs()

    def generate_stubs(self):
        root, tried = find_proto()
        if root is None:
            raise SystemExit(
                "rpgpe setup: cannot find rpgpe/v1/rpgpe.proto; tried:\n  "
                + "\n  ".join(os.path.normpath(t) for t in tried)
                + "\nset RPGPE_PROTO to the file, or build from the repository "
                "(pip install ./python from its root)")
        protoc = find_tool("PROTOC", "protoc")
        plugin = find_tool("GRPC_PYTHON_PLUGIN", "grpc_python_plugin")
        out = os.path.join(self.build_lib, *GENERATED_PACKAGE)
        os.makedirs(out, exist_ok=True)
        command = [
            protoc,
            f"-I{root}",
            f"--python_out={out}",
            f"--grpc_python_out={out}",
            f"--plugin=protoc-gen-grpc_python={plugin}",
            os.path.join(root, PROTO_NAME),
        ]
        print("rpgpe setup: " + " ".join(command), file=sys.stderr)
        subprocess.run(command, check=True)

        # Packages for the generated modules: rpgpe/_proto, rpgpe/_proto/rpgpe, .../v1.
        for package_dir in (out, os.path.join(out, "rpgpe"), os.path.join(out, "rpgpe", "v1")):
            init = os.path.join(package_dir, "__init__.py")
            if not os.path.exists(init):
                with open(init, "w", encoding="utf-8") as f:
                    f.write('"""Generated from proto/rpgpe/v1/rpgpe.proto at build time."""\n')

        # The service stub imports the messages by their proto path; make it
        # absolute within this package.
        grpc_module = os.path.join(out, "rpgpe", "v1", "rpgpe_pb2_grpc.py")
        with open(grpc_module, encoding="utf-8") as f:
            text = f.read()
        old = "from rpgpe.v1 import rpgpe_pb2 as"
        if old not in text:
            raise SystemExit(f"rpgpe setup: {grpc_module} has no '{old}' line to rewrite")
        text = text.replace(old, "from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as")
        with open(grpc_module, "w", encoding="utf-8") as f:
            f.write(text)


class BuildCoreExtension(build_ext):
    """The extension rpgpe._core (python/core): copied from $RPGPE_CORE_EXTENSION when a
    build tree made it (the tree's `all` installs the SDK that way: one compile, the C++
    workers' flags), otherwise built here by CMake from the repository, the target rpgpe_core
    alone, in build/core-cmake (Debian's cmake, g++, pybind11-dev and the tree's build
    dependencies: deploy/install-deps.sh --build-only)."""

    def build_extension(self, ext):
        target = self.get_ext_fullpath(ext.name)
        os.makedirs(os.path.dirname(target), exist_ok=True)
        built = os.environ.get("RPGPE_CORE_EXTENSION")
        if not built:
            source = os.path.normpath(os.path.join(HERE, ".."))
            if not os.path.isfile(os.path.join(source, "common", "policy.h")):
                raise SystemExit("rpgpe setup: rpgpe._core is built from the repository's "
                                 f"common/ (not found under {source}); install from a checkout "
                                 "(pip install ./python from its root) or set "
                                 "RPGPE_CORE_EXTENSION to a built _core module")
            tree = os.path.join(HERE, "build", "core-cmake")
            configure = ["cmake", "-S", source, "-B", tree, "-DCMAKE_BUILD_TYPE=RelWithDebInfo",
                         "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O2 -DNDEBUG",
                         "-DRPGPE_BUILD_TESTS=OFF", "-DRPGPE_PYTHON_SDK=OFF",
                         "-DRPGPE_PYTHON_CORE=ON", f"-DPython_EXECUTABLE={sys.executable}"]
            for command in (configure, ["cmake", "--build", tree, "--target", "rpgpe_core",
                                        "-j", str(len(os.sched_getaffinity(0)))]):
                print("rpgpe setup: " + " ".join(command), file=sys.stderr)
                subprocess.run(command, check=True)
            built = os.path.join(tree, "python-core", os.path.basename(target))
            if not os.path.isfile(built):
                raise SystemExit(f"rpgpe setup: CMake did not produce {built}")
        shutil.copyfile(built, target)


setup(cmdclass={"build_py": BuildPyWithStubs, "build_ext": BuildCoreExtension},
      ext_modules=[Extension("rpgpe._core", sources=[])])

"""Generates brickray/_proto/ (master_pb2, master_pb2_grpc) from ../master.proto while building."""
import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO = HERE.parent  # proto/: master.proto


class BuildWithStubs(build_py):
    def run(self):
        from grpc_tools import protoc
        import grpc_tools

        out = HERE / "brickray" / "_proto"
        out.mkdir(exist_ok=True)
        include = pathlib.Path(grpc_tools.__file__).parent / "_proto"
        rc = protoc.main(["protoc", f"-I{PROTO}", f"-I{include}", f"--python_out={out}",
                          f"--grpc_python_out={out}", str(PROTO / "master.proto")])
        if rc != 0:
            raise SystemExit(f"protoc failed on {PROTO / 'master.proto'}")
        # The generated service module imports its messages as a top-level module.
        grpc_file = out / "master_pb2_grpc.py"
        grpc_file.write_text(grpc_file.read_text().replace("import master_pb2 as", "from . import master_pb2 as"))
        super().run()


setup(cmdclass={"build_py": BuildWithStubs})

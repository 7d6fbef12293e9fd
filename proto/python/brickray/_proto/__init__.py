# Generated at build time from proto/master.proto (setup.py): master_pb2, master_pb2_grpc.

// brickray_stall_worker: a worker that takes tiles and never answers, for the integration
// tests of re-issue (a dead or hung worker, deterministically).
//   brickray_stall_worker MASTER CAPACITY NAME
// Connects to the master's Tiles service, says hello with CAPACITY tiles in flight, prints
// "took N tile(s)" after each task it receives, and never sends a result. It runs until it is
// killed or the master ends the stream.
#include <grpcpp/grpcpp.h>

#include "master.grpc.pb.h"

#include <cstdio>
#include <cstdlib>
#include <string>

#include "proto/grpc_util.h"

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s MASTER CAPACITY NAME\n", argv[0]);
    return 2;
  }
  namespace pb = ::brickray::v1;
  auto stub = pb::Tiles::NewStub(brickray::makeChannel(argv[1]));
  grpc::ClientContext ctx;
  auto stream = stub->Work(&ctx);
  pb::WorkerMessage hello;
  hello.mutable_hello()->set_name(argv[3]);
  hello.mutable_hello()->set_threads(1);
  hello.mutable_hello()->set_capacity(std::atoi(argv[2]));
  if (!stream->Write(hello)) {
    std::fprintf(stderr, "stall worker: the master refused the hello\n");
    return 1;
  }
  pb::MasterMessage m;
  int took = 0;
  while (stream->Read(&m)) {
    if (m.has_welcome()) std::printf("welcome %llu\n", (unsigned long long)m.welcome());
    if (m.has_task()) std::printf("took %d tile(s)\n", ++took);
    std::fflush(stdout);
  }
  std::printf("stream ended: %s\n", stream->Finish().error_message().c_str());
  return 0;
}

add_subdirectory(render)

# brickray_worker_node: what a worker process adds to the render core: the BrickSource over
# the node's DataServer (shared memory + its gRPC client).
add_library(brickray_worker_node node/dataserver_brick_source.cpp)
target_link_libraries(brickray_worker_node PUBLIC brickray_render brickray_dataserver_rpc)

# brickray_worker_tiles: the worker's link to the master (Tiles stream), and brickray-worker.
add_library(brickray_worker_tiles tile_worker.cpp)
target_link_libraries(brickray_worker_tiles PUBLIC brickray_render PRIVATE brickray_proto TBB::tbb)
add_executable(brickray-worker worker_main.cpp)
target_link_libraries(brickray-worker PRIVATE brickray_worker_tiles brickray_worker_node brickray_proto CLI11::CLI11)

# The user-facing CLI: brickray render | info | tf | ingest.
add_executable(brickray cli/brickray_main.cpp cli/client_command.cpp cli/cluster_command.cpp)
target_link_libraries(brickray PRIVATE brickray_worker_node brickray_render brickray_dataserver brickray_master_rpc
  brickray_proto brickray_common TBB::tbb CLI11::CLI11 nlohmann_json::nlohmann_json)

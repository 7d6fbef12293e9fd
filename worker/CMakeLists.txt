add_subdirectory(render)

# brickray_worker_node: what a worker process adds to the render core: the BrickSource over
# the node's DataServer (shared memory + its gRPC client).
add_library(brickray_worker_node node/dataserver_brick_source.cpp)
target_link_libraries(brickray_worker_node PUBLIC brickray_render brickray_dataserver_rpc)

# The user-facing CLI: brickray render | info | tf | ingest.
add_executable(brickray cli/brickray_main.cpp)
target_link_libraries(brickray PRIVATE brickray_worker_node brickray_render brickray_dataserver brickray_common TBB::tbb CLI11::CLI11)

# brickray_dataserver: ingest into the Zarr store, and the DataServer without its RPC layer
# (the shared-memory segment and slot table, chunk ownership and cache). No gRPC.
add_library(brickray_dataserver
  ingest.cpp
  tiff_source.cpp
  vdb_source.cpp
  shm_segment.cpp
  slot_table.cpp
  chunk_source.cpp
  data_server.cpp
)
target_link_libraries(brickray_dataserver PUBLIC brickray_common Threads::Threads PRIVATE nlohmann_json::nlohmann_json TBB::tbb PkgConfig::OIIO OpenVDB::openvdb rt)

# brickray_dataserver_rpc: the gRPC service and the worker-side client (the one place that
# converts the DataServer's messages).
add_library(brickray_dataserver_rpc rpc_service.cpp cache_client.cpp)
target_link_libraries(brickray_dataserver_rpc PUBLIC brickray_dataserver PRIVATE brickray_proto)

add_executable(brickray-dataserver dataserver_main.cpp)
target_link_libraries(brickray-dataserver PRIVATE brickray_dataserver_rpc brickray_proto CLI11::CLI11)

# `brickray ingest | index | info` (dataserver/cli).
add_library(brickray_store_cli cli/store_commands.cpp)
target_link_libraries(brickray_store_cli PUBLIC brickray_common CLI11::CLI11 PRIVATE brickray_dataserver)

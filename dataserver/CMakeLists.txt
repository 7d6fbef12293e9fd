# brickray_dataserver: ingest into the Zarr store (the shared-memory cache and the peer fetch
# service follow). No gRPC yet.
add_library(brickray_dataserver
  ingest.cpp
  tiff_source.cpp
  vdb_source.cpp
)
target_link_libraries(brickray_dataserver PUBLIC brickray_common PRIVATE nlohmann_json::nlohmann_json TBB::tbb PkgConfig::OIIO OpenVDB::openvdb)

# brickray_common: math, camera, scene, volumes and importers, min/max grid, images, the
# Zarr store and the zstd codec.
add_library(brickray_common
  error.cpp
  memory.cpp
  crc32c.cpp
  secret_file.cpp
  volume.cpp
  importer.cpp
  raw_importer.cpp
  nrrd_importer.cpp
  nifti_importer.cpp
  camera.cpp
  scene.cpp
  quality_model.cpp
  image.cpp
  image_io.cpp
  png_writer.cpp
  minmax_grid.cpp
  procedural.cpp
  transfer_function.cpp
  zstd_codec.cpp
  zarr_store.cpp
  multiscale.cpp
  brick.cpp
  tile_planes.cpp
  mesh.cpp
  vdb_volume.cpp
)
target_include_directories(brickray_common PUBLIC ${PROJECT_SOURCE_DIR})
target_include_directories(brickray_common PRIVATE ${BRICKRAY_NIFTI_INCLUDE} ${BRICKRAY_TEEM_INCLUDE})
target_link_libraries(brickray_common
  PUBLIC TBB::tbb
  PRIVATE nlohmann_json::nlohmann_json assimp::assimp OpenVDB::openvdb PkgConfig::OIIO Imath::Imath zstd::libzstd_shared
          ${BRICKRAY_NIFTIIO_LIB} ${BRICKRAY_ZNZ_LIB} ${BRICKRAY_TEEM_LIB} ZLIB::ZLIB m)

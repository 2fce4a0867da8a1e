cmake_minimum_required(VERSION 3.16)
project(ndt_vs_pcl CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# No -march=native: Eigen objects must have the same alignment as in Debian's libpcl build.
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")

# Debian's VTK 9.1 config names MPI::MPI_C in a link interface (VTK::mpi) without finding MPI;
# PCL's io component pulls VTK in. Nothing here uses MPI, so an empty stand-in target suffices.
find_package(MPI QUIET COMPONENTS C)
if(NOT TARGET MPI::MPI_C)
  add_library(MPI::MPI_C INTERFACE IMPORTED)
endif()

find_package(PCL 1.13 REQUIRED COMPONENTS common io registration filters search kdtree)

add_executable(pcl_ndt pcl_ndt.cpp)
target_include_directories(pcl_ndt PRIVATE ${PCL_INCLUDE_DIRS})
target_compile_definitions(pcl_ndt PRIVATE ${PCL_DEFINITIONS})
target_link_libraries(pcl_ndt PRIVATE ${PCL_LIBRARIES})

cmake_minimum_required(VERSION 3.18)
project(emps_native LANGUAGES CXX)

# Native EMPS implementations, each an optional pybind11 module installed at the
# top level of site-packages (emps_cpp, emps_cuda, and emps_cuda_host: the CUDA kernels'
# bodies built by the C++ compiler, for tests without a GPU). A missing toolchain makes an
# implementation unavailable; it never fails the build.
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
find_package(pybind11 CONFIG REQUIRED)

option(EMPS_BUILD_CPP "Build the cpp / cpp-classic / openmp module" ON)
option(EMPS_BUILD_CUDA "Build the CUDA module when nvcc is found" ON)
option(EMPS_BUILD_CUDA_HOST "Build emps_cuda_host (the CUDA kernels' bodies on the CPU; C++ only)" ON)

if(EMPS_BUILD_CPP AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/impls/cpp/src/CMakeLists.txt")
  add_subdirectory(impls/cpp/src)
endif()
if((EMPS_BUILD_CUDA OR EMPS_BUILD_CUDA_HOST) AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/impls/cuda/src/CMakeLists.txt")
  add_subdirectory(impls/cuda/src)
endif()

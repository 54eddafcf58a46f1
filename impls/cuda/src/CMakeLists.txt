# impls/cuda/src/CMakeLists.txt: the `emps_cuda` pybind11 module (cuda-classic, cuda).
# Scheme: docs/EMPS-SPEC.md section 2 (kernels in emps_cuda.cu). Built only when CMake finds a
# CUDA compiler (check_language); otherwise a message, and the implementations report
# themselves unavailable. Never fails the project's build for want of CUDA.
include(CheckLanguage)
check_language(CUDA)
if(NOT CMAKE_CUDA_COMPILER)
  message(STATUS "emps_cuda: no CUDA compiler found (check_language(CUDA)); cuda and cuda-classic are not built")
  return()
endif()

# sm_90 machine code (H100/H200) plus generic compute_90 PTX for later GPUs
if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
  set(CMAKE_CUDA_ARCHITECTURES "90-real;90-virtual")
endif()
enable_language(CUDA)
find_package(CUDAToolkit REQUIRED)

pybind11_add_module(emps_cuda MODULE module.cpp emps_cuda.cu)
set_target_properties(emps_cuda PROPERTIES
  CUDA_STANDARD 17
  CUDA_STANDARD_REQUIRED ON
  CUDA_ARCHITECTURES "${CMAKE_CUDA_ARCHITECTURES}"
  CUDA_RUNTIME_LIBRARY Static)
# no fast math anywhere: IEEE division and sqrt (the f64 agreement needs them);
# -lineinfo for compute-sanitizer / ncu source lines; resource usage in the build log
target_compile_options(emps_cuda PRIVATE
  $<$<COMPILE_LANGUAGE:CUDA>:-lineinfo --expt-relaxed-constexpr -Xptxas=-warn-spills>)
target_link_libraries(emps_cuda PRIVATE CUDA::cudart_static)
message(STATUS "emps_cuda: CUDA ${CMAKE_CUDA_COMPILER_VERSION}, architectures ${CMAKE_CUDA_ARCHITECTURES}")

install(TARGETS emps_cuda LIBRARY DESTINATION .)

# impls/cuda/src/CMakeLists.txt: two pybind11 modules from one binding source (module.cpp).
# emps_cuda_host: the host launcher (host_engine.cpp), the CUDA kernels' per-particle
# bodies (cuda_bodies.hpp) built by the C++ compiler and looped over the particles on the
# CPU, so the kernels' logic is tested without a GPU or nvcc; not a registered
# implementation. emps_cuda (cuda-classic, cuda): the CUDA engines (engine_classic.cu,
# engine_tuned.cu, kernels in kernels_*.cuh), built only when CMake finds a CUDA compiler
# (check_language); otherwise a message, and the implementations report themselves
# unavailable. Never fails the project's build for want of CUDA.
# Scheme: docs/EMPS-SPEC.md section 2 (see the sources).
if(EMPS_BUILD_CUDA_HOST)
  pybind11_add_module(emps_cuda_host MODULE module.cpp host_engine.cpp)
  target_compile_definitions(emps_cuda_host PRIVATE EMPS_CUDA_HOST=1)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang|IntelLLVM")
    # no FMA contraction, no fast math: the host build rounds as the spec's arithmetic
    target_compile_options(emps_cuda_host PRIVATE -O2 -ffp-contract=off)
  endif()
  install(TARGETS emps_cuda_host LIBRARY DESTINATION emps_bench)
endif()
if(NOT EMPS_BUILD_CUDA)
  return()
endif()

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

pybind11_add_module(emps_cuda MODULE module.cpp emps_cuda.cu engine_classic.cu engine_tuned.cu)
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

install(TARGETS emps_cuda LIBRARY DESTINATION emps_bench)

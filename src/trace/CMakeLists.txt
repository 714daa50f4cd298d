# bokeh_trace: the reference ray tracer (scene format, lens sampling, integrator).
add_library(bokeh_trace STATIC
  scene.cpp
  texture_io.cpp
  lens_sampler.cpp
  tracer.cpp)
target_link_libraries(bokeh_trace PUBLIC bokeh_core)
add_library(bokeh::trace ALIAS bokeh_trace)

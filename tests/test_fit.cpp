// bokeh fit tests (docs/fit.md)
#include <gtest/gtest.h>

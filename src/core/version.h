#pragma once
#define BOKEH_VERSION "0.1.0"

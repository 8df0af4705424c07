/* The one translation unit that defines the generated tables (in flash on AVR). */
#include "hal_config.h"
#define EXO_DESIGN_DEFINE_TABLES
#include "exo_design.h"

/* Build-time choice of the HAL back end (ArduPilot's CONFIG_HAL_BOARD pattern): exactly one
 * of HAL_BACKEND_AVR / HAL_BACKEND_SIL, from the Makefile; anything else stops the build. */
#ifndef HAL_CONFIG_H_
#define HAL_CONFIG_H_

#if defined(HAL_BACKEND_AVR) && defined(HAL_BACKEND_SIL)
#error "Define only one of HAL_BACKEND_AVR and HAL_BACKEND_SIL"
#elif defined(HAL_BACKEND_AVR)
#include <avr/pgmspace.h>
#define HAL_FLASH PROGMEM
#elif defined(HAL_BACKEND_SIL)
#define HAL_FLASH
#else
#error "Unknown HAL back end: define HAL_BACKEND_AVR or HAL_BACKEND_SIL (see firmware/Makefile)"
#endif

#endif /* HAL_CONFIG_H_ */

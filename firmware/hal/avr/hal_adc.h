/* hal_adc_wait inline: the estimator loop calls it 16 times per tick, and a call there makes
 * avr-gcc spill the loop's state to the stack around it. */
#ifndef HAL_ADC_H_
#define HAL_ADC_H_

#include <stdint.h>
#include <util/atomic.h>

extern volatile uint16_t hal_avr_adc_value[EXO_NMASS];
extern volatile uint8_t hal_avr_adc_done; /* sensors converted in the current sequence */

#define hal_adc_wait hal_avr_adc_wait
static inline uint16_t hal_avr_adc_wait(uint8_t sensor) {
    while (hal_avr_adc_done <= sensor) {
    }
    uint16_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = hal_avr_adc_value[sensor]; }
    return v;
}

#endif /* HAL_ADC_H_ */

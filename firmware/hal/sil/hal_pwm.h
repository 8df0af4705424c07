/* The control step's bridge update of the SIL back end (hal.h: hal_pwm_set). */
#ifndef HAL_PWM_H_
#define HAL_PWM_H_

#include <stdint.h>

static inline void hal_pwm_set(uint8_t channel, uint16_t duty, uint8_t reverse) {
    hal_pwm_write(channel, duty, reverse);
}

#endif /* HAL_PWM_H_ */

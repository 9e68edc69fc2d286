// What a light sends to a point. Mirrored by cpu_reference::light_sample.

struct LightSample {
    // Unit vector towards the light.
    to_light: vec3<f32>,
    // How far the shadow ray goes (the point light's distance; large for directional).
    t_max: f32,
    // Incident radiance before attenuation.
    radiance: vec3<f32>,
}

fn light_sample(light: LightInfo, p: vec3<f32>, ds_ref: f32) -> LightSample {
    if light.point == 0u {
        return LightSample(light.vector, 1e30, light.radiance);
    }
    let to = light.vector - p;
    let r2 = max(dot(to, to), 0.25 * ds_ref * ds_ref);
    let r = sqrt(r2);
    return LightSample(to / r, r, light.radiance * (light.distance2 / r2));
}

<!-- The lecture's example: a single flat polygon with a bump map (the lecture's wave-motion
     height, h sin(t + xs u) + h sin(t + zs v), sampled), lit by one point light; rotate the
     light with the light-angle option of bumpfit render. On a flat polygon
     n_u = n_v = 0, so Blinn's tangent-plane normal is exact. -->
<scene version="3.0.0">
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, -1.2, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><matrix value="1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1"/></transform>
        <bsdf type="bumpfit">
            <string name="procedural" value="wave(height=128, width=128, xs=40, zs=30)"/>
            <float name="scale" value="0.01"/>
            <float name="radius" value="0"/>
            <string name="normal_model" value="exact"/>
            <string name="scheme" value="bicubic"/>
            <rgb name="albedo" value="0.7, 0.7, 0.75"/>
            <float name="ks" value="0.3"/>
            <float name="shininess" value="40"/>
        </bsdf>
    </shape>
    <emitter type="point">
        <point name="position" value="1.5, 0.0, 2.0"/>
        <rgb name="intensity" value="8, 8, 8"/>
    </emitter>
</scene>
